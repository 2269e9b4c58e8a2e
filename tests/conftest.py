import sys
from pathlib import Path

# Shared test cells (tests/cells.py) are imported by plain name from every test folder.
sys.path.insert(0, str(Path(__file__).parent))
