
import pytest


@pytest.fixture
def home(tmp_path, monkeypatch):
    """An empty FMGRASP_HOME and the embedded (eager) mode, for one test."""
    monkeypatch.setenv("FMGRASP_HOME", str(tmp_path / "home"))
    for var in ("FMGRASP_BROKER_URL", "FMGRASP_RESULT_BACKEND", "FMGRASP_QUEUE"):
        monkeypatch.delenv(var, raising=False)
    from workers import app as app_module

    app_module.configure()
    yield tmp_path / "home"
    app_module.configure()
