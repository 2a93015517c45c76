import os
import sys

import pytest

sys.path.insert(0, os.path.dirname(__file__))
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHARED = os.path.join(os.path.dirname(ROOT), "shared", "data")
SAMPLE = os.path.join(ROOT, "samples", "walker.usdc")


@pytest.fixture
def stage_path(tmp_path):
    from helpers import make_stage
    return make_stage(str(tmp_path / "anim.usdc"), frames=40)
