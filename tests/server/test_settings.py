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


def test_the_keys_are_secrets_that_never_print(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("TEDI_API_KEY", "api-s3cret")
    monkeypatch.setenv("TEDI_ADMIN_KEY", "admin-s3cret")
    s = Settings()
    for shown in (repr(s), str(s), s.model_dump_json(), str(s.model_dump())):
        assert "s3cret" not in shown and "**********" in shown
    assert s.api_key is not None and s.api_key.get_secret_value() == "api-s3cret"
    assert s.admin_key is not None and s.admin_key.get_secret_value() == "admin-s3cret"
    assert Settings(api_key=None).api_key is None
