import sys

from fodmp_cli.cli import main

sys.exit(main())
