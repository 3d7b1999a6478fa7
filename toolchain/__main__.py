"""`python -m toolchain` is the `toolchain` command."""

import sys

from toolchain.cli import main

sys.exit(main())
