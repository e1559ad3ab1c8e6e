"""Test layout: ``unit/`` (fast, one file per module) and ``integration/`` (commands end to end,
studies, the estimators' claims over seeded Monte Carlo runs and the experiment scripts). Both
import the shared scenarios of ``_paper.py`` from this directory."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
