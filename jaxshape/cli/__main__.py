"""``python -m jaxshape.cli``: the ``jaxshape`` command."""

import sys

from . import main

sys.exit(main())
