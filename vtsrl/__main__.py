"""`python -m vtsrl <command>`: the same command line as the `vtsrl` console script."""

from train.cli import main

raise SystemExit(main())
