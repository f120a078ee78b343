import sys

from arcpro_geo.processing.cli import main

sys.exit(main())
