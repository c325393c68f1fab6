import sys

from featrecon.cli import main

sys.exit(main())
