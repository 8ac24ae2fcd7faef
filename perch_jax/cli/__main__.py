import sys

from perch_jax.cli.main import main

sys.exit(main())
