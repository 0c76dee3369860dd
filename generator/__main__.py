"""python -m codesign.generator: the generate-fmu command."""
import sys

from .cli import main

sys.exit(main())
