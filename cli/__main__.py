import sys

from vhma.cli.main import main

sys.exit(main())
