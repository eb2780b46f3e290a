"""``python -m jaxmorph.cli``."""

import sys

from ._main import main

sys.exit(main())
