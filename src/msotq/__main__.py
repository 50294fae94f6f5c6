import sys

from msotq.cli import main

sys.exit(main())
