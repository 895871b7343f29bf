import sys

from gal_ppl.cli import main

sys.exit(main())
