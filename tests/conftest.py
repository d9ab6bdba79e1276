import os
import sys

# The NumPy reference sits beside the env's tests; import it by name whatever pytest's import mode.
sys.path.insert(0, os.path.join(os.path.dirname(__file__), "envs", "limo"))
