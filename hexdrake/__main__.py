import sys

from hexdrake.cli import main

sys.exit(main())
