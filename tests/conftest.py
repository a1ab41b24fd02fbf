import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import pytest  # noqa: E402


@pytest.fixture(autouse=True)
def _own_user_cache_directory(tmp_path_factory, monkeypatch):
    """Each test its own user cache directory (calibrate.solve_cache's results, the detection
    cache's fallback): no test reuses a result another test solved, and ~/.cache stays untouched."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path_factory.mktemp("user-cache")))
