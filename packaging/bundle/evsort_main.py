"""Entry script of the desktop bundle: the ``evsort`` command, GUI and CLI in one executable.

``freeze_support`` must run first: ``evsort classify --jobs N`` starts its workers with the
``spawn`` method, which in a frozen program re-runs this executable with worker arguments.
"""

import multiprocessing
import sys

if __name__ == "__main__":
    multiprocessing.freeze_support()
    from evsort.app.cli.main import main

    sys.exit(main())
