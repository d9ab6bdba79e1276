import os
import sys

# The NumPy reference sits beside the tests; import it by name whatever pytest's import mode.
sys.path.insert(0, os.path.dirname(__file__))
