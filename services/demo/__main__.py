"""``veg demo record`` (record.py) and ``veg demo parse`` (parse.py)."""

import sys

from services.demo.record import main

if __name__ == "__main__":
    sys.exit(main())
