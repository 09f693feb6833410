import sys

from torchrecon.cli import main

sys.exit(main())
