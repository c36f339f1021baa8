"""The tests run against a live server whose URLs the runner passes in the environment
(clients/python/run_tests.sh starts `cutpose serve` on free ports)."""

import os
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
ROOT = HERE.parents[2]


@pytest.fixture(scope="session")
def http_url():
    url = os.environ.get("CUTPOSE_HTTP_URL")
    if not url:
        pytest.fail("CUTPOSE_HTTP_URL is not set: run clients/python/run_tests.sh")
    return url


@pytest.fixture(scope="session")
def grpc_addr():
    addr = os.environ.get("CUTPOSE_GRPC_ADDR")
    if not addr:
        pytest.fail("CUTPOSE_GRPC_ADDR is not set: run clients/python/run_tests.sh")
    return addr


@pytest.fixture(scope="session")
def frame_files():
    d = ROOT / "examples" / "frame"
    return d / "rgb.png", d / "depth.png", d / "camera.json"
