"""python -m codesign.optimizer: the codesign command."""
import sys

from .cli import main

sys.exit(main())
