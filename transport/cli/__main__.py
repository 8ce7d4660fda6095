"""`python -m transport.cli` is the `slam` command."""

import sys

from transport.cli.main import main

sys.exit(main())
