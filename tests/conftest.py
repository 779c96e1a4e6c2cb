import sys
from pathlib import Path

# Make tests/cages.py importable as `cages` whatever the invocation directory.
sys.path.insert(0, str(Path(__file__).parent))
