import sys

from garmage.cli import main

sys.exit(main())
