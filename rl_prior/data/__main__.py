import sys

from rl_prior.data.cli import main

sys.exit(main())
