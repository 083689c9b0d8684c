import sys

from evsort.inspection.cli.main import main

sys.exit(main())
