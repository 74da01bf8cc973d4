"""``python -m npbrs``: the ``npbrs`` command."""

import sys

from npbrs.cli import main

sys.exit(main())
