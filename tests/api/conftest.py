from __future__ import annotations

import threading

import pytest
from fastapi.testclient import TestClient

from app.main import create_app

from .support import OP, service_settings


@pytest.fixture(autouse=True)
def no_thread_left():
    """Every test must close everything it started (bus, cycle thread, job thread, sim)."""
    before = set(threading.enumerate())
    yield
    left = [t for t in threading.enumerate() if t not in before and t.is_alive()]
    for t in left:  # a thread that is finishing its last statement: wait for it, not a sleep
        t.join(5.0)
    still = [t.name for t in left if t.is_alive()]
    assert still == [], f"threads left running: {still}"


@pytest.fixture
def make_service(tmp_path):
    """Factory: a started app (lifespan on) with its own data dir and virtual channel."""
    opened = []

    def make(settings=None, name="data"):
        app = create_app(settings or service_settings(), tmp_path / name)
        client = TestClient(app)
        client.__enter__()
        opened.append(client)
        return client

    yield make
    for c in reversed(opened):
        c.__exit__(None, None, None)


@pytest.fixture
def client(make_service):
    return make_service()


@pytest.fixture
def homed(client):
    r = client.post("/api/v1/drives/home", headers=OP, json={})
    assert r.status_code == 200, r.text
    return client
