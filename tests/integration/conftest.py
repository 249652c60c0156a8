"""The real-Flower integration tests run one after another on one pytest-xdist worker.

``scripts/test.sh`` runs the suite with ``-n 2 --dist loadgroup``: every test in this folder
is put in the group ``flwr``, so no two of them race for ports or cores, while the other
worker takes the unit tests.
"""

from __future__ import annotations

from pathlib import Path

import pytest

_HERE = Path(__file__).parent


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if _HERE in Path(item.path).parents:
            item.add_marker(pytest.mark.xdist_group("flwr"))
