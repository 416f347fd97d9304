from __future__ import annotations

import re

import pytest

from tedi_server.settings import Settings
from tests.helpers.paths import REPO

README = REPO / "README.md"


def test_the_readme_documents_every_setting_with_its_default() -> None:
    table = dict(re.findall(r"^\| `TEDI_(\w+)` \| `([^`]*)` \|", README.read_text(), re.M))
    fields = Settings.model_fields
    assert set(table) == {name.upper() for name in fields}
    for name, field in fields.items():
        assert table[name.upper()] == str(field.default), name


def test_settings_come_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("TEDI_MAX_SESSIONS", "3")
    monkeypatch.setenv("TEDI_DEVICE", "cuda")
    s = Settings()
    assert s.max_sessions == 3 and s.device == "cuda"
    monkeypatch.setenv("TEDI_PORT", "-1")
    with pytest.raises(ValueError, match="port"):
        Settings()


def test_device_auto_picks_cuda_where_torch_sees_it_else_cpu(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import torch

    monkeypatch.delenv("TEDI_DEVICE", raising=False)
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert Settings().device == "cpu"
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert Settings().device == "cuda" and Settings(device="auto").device == "cuda"
    assert Settings(device="cpu").device == "cpu"  # an explicit device is kept


def test_a_replica_tag_is_short_lowercase_and_alphanumeric() -> None:
    assert Settings(replica="a1").replica == "a1"
    for bad in ("A", "a-b", "", "x" * 17):
        with pytest.raises(ValueError, match="replica"):
            Settings(replica=bad)
