"""Bearer tokens: from the environment, or made once and kept where only their owner can read them."""

import os
import stat

import pytest

from server.api.auth import load_or_create_tokens


def test_tokens_are_made_once_kept_owner_only_and_shown_once(tmp_path, monkeypatch):
    monkeypatch.delenv("DEBRIDE_OPERATOR_TOKEN", raising=False)
    monkeypatch.delenv("DEBRIDE_RESEARCHER_TOKEN", raising=False)
    path = tmp_path / "tokens.json"
    said: list[str] = []
    first = load_or_create_tokens(path, said.append)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert len(said) == 2 and first.operator in said[0] and first.researcher in said[1]
    assert first.operator != first.researcher and len(first.operator) >= 24
    said.clear()
    again = load_or_create_tokens(path, said.append)
    assert again == first and said == []  # the same tokens, not printed again
    assert again.role_of(first.operator) == "operator" and again.role_of(first.researcher) == "researcher"
    assert again.role_of("guess") is None


def test_the_environment_wins_and_a_readable_file_is_refused(tmp_path, monkeypatch):
    monkeypatch.setenv("DEBRIDE_OPERATOR_TOKEN", "op-from-env")
    monkeypatch.setenv("DEBRIDE_RESEARCHER_TOKEN", "re-from-env")
    path = tmp_path / "tokens.json"
    t = load_or_create_tokens(path, lambda _m: None)
    assert (t.operator, t.researcher) == ("op-from-env", "re-from-env") and not path.exists()
    path.write_text("{}")
    os.chmod(path, 0o644)
    with pytest.raises(PermissionError, match="readable by others"):
        load_or_create_tokens(path, lambda _m: None)
    monkeypatch.setenv("DEBRIDE_RESEARCHER_TOKEN", "op-from-env")
    os.chmod(path, 0o600)
    with pytest.raises(ValueError, match="must differ"):
        load_or_create_tokens(path, lambda _m: None)
