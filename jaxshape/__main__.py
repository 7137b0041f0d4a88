"""``python -m jaxshape``: the ``jaxshape`` command (same as ``python -m jaxshape.cli``)."""

import sys

from .cli import main

sys.exit(main())
