"""The compiled contract (dbc.compiled): cantools' parse persisted, equal to a fresh parse,
rebuilt when corrupt, and a candump analysis that never imports cantools or python-can."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import cantools
import pytest

from dbc import DBC_PATH
from dbc.compiled import _MESSAGE_FIELDS, _SIGNAL_FIELDS, cache_dir
from dbc.contract import compiled_contract, load_contract, load_foreign_contract
from tests.tools.logs.test_analyze_outputs import FD_DBC

ROOT = Path(__file__).resolve().parents[2]
OVERLAP_DBC = ('VERSION ""\n\nBU_: A\n\nBO_ 256 Steering: 8 A\n SG_ P : 0|16@1+ (1,0) [0|65535] "" A\n'
               ' SG_ Q : 8|16@1+ (1,0) [0|65535] "" A\n')   # overlapping signals: strict=False only


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.delenv("TRIKE_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    return cache_dir()


def _dbcs(tmp_path):
    fd = tmp_path / "fd.dbc"
    fd.write_text(FD_DBC)
    overlap = tmp_path / "overlap.dbc"
    overlap.write_text(OVERLAP_DBC)
    return [None, ROOT / "tests/data/test_endianness.dbc", fd, overlap]


def _attrs(owner):
    return None if owner.dbc is None else {k: a.value for k, a in owner.dbc.attributes.items()
                                           if isinstance(a.value, (int, float, str))}


def _assert_same_as_cantools(compiled_db, fresh_db):
    assert _attrs(compiled_db) == _attrs(fresh_db)
    assert [m.name for m in compiled_db.messages] == [m.name for m in fresh_db.messages]
    for cm, m in zip(compiled_db.messages, fresh_db.messages):
        for f in _MESSAGE_FIELDS:
            got, want = getattr(cm, f), getattr(m, f)
            assert (type(got), got) == (type(want), want) or list(got) == list(want), (m.name, f)
        assert _attrs(cm) == _attrs(m), m.name
        assert [s.name for s in cm.signals] == [s.name for s in m.signals]
        for cs, s in zip(cm.signals, m.signals):
            for f in _SIGNAL_FIELDS:
                got, want = getattr(cs, f), getattr(s, f)
                if isinstance(want, (list, tuple)):
                    got, want = list(got), list(want)
                assert type(got) is type(want) and got == want, (m.name, s.name, f, got, want)
            assert cs.choices == (None if s.choices is None else {k: str(v) for k, v in s.choices.items()})


@pytest.mark.parametrize("which", range(4), ids=["trike", "endianness", "canfd", "lenient"])
def test_cached_form_equals_a_fresh_cantools_parse(tmp_path, cache, which):
    path = _dbcs(tmp_path)[which]
    first = compiled_contract(path)                      # parses with cantools, writes the cache
    assert len(list(cache.glob("*.json"))) == 1
    again = compiled_contract(path)                      # read back from the cache
    assert again.db._real is None
    strict = which != 3
    fresh = cantools.database.load_file(str(path or DBC_PATH), strict=strict)
    for c in (first, again):
        _assert_same_as_cantools(c.db, fresh)
    ref = load_contract() if path is None else load_foreign_contract(path)
    assert again.by_name == ref.by_name                  # every MessageSpec field (not the cantools object)
    assert again.db.strict is strict
    # what the compiled form does not hold is cantools' own, parsed on first use
    name = fresh.messages[0].name
    data = bytes(fresh.messages[0].length)
    try:
        want = fresh.get_message_by_name(name).decode(data)
    except cantools.database.DecodeError:   # the overlapping DBC: cantools' own error, both ways
        with pytest.raises(cantools.database.DecodeError):
            again[name].cantools_message.decode(data)
    else:
        assert again[name].cantools_message.decode(data) == want


def test_a_corrupt_or_stale_cache_is_ignored_and_rebuilt(cache):
    compiled_contract()
    (entry,) = cache.glob("*.json")
    for bad in ("{not json", json.dumps({"schema": -1}), json.dumps({"schema": 1, "messages": [{}]})):
        entry.write_text(bad)
        c = compiled_contract()
        assert c.by_name == load_contract().by_name
        assert json.loads(entry.read_text())["schema"] == 1


def test_a_changed_dbc_is_a_new_entry(tmp_path, cache):
    p = tmp_path / "x.dbc"
    p.write_text(OVERLAP_DBC.replace("Q : 8|16", "Q : 16|16"))
    assert compiled_contract(p).db.strict
    p.write_text(OVERLAP_DBC)
    assert not compiled_contract(p).db.strict
    assert len(list(cache.glob("*.json"))) == 2


def test_an_unwritable_cache_only_costs_the_parse(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("")
    monkeypatch.delenv("TRIKE_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(blocker))       # a file: no directory can be made in it
    assert compiled_contract().by_name == load_contract().by_name


def test_a_broken_dbc_is_an_error_and_not_cached(tmp_path, cache):
    bad = tmp_path / "bad.dbc"
    bad.write_text("BO_ 1 X: 99999 nonsense\n SG_ ???\n")
    with pytest.raises(ValueError, match="bad.dbc"):
        compiled_contract(bad)
    assert not cache.exists() or not list(cache.glob("*.json"))


def test_analyze_of_a_candump_log_imports_neither_cantools_nor_python_can(tmp_path, cache):
    """Second run (the cache has seen trike.dbc): the whole analysis, report included."""
    code = ("import sys, tools.logs.analyze as a; "
            "rep = a.analyze_log(sys.argv[1]); "
            "assert rep['frames'] > 0, rep; "
            "print(sorted(m for m, v in sys.modules.items() "
            "             if v is not None and m.split('.')[0] in ('cantools', 'can', 'asammdf')))")
    env = {**os.environ, "XDG_CACHE_HOME": str(cache.parent.parent), "PYTHONPATH": str(ROOT)}
    env.pop("TRIKE_CACHE_DIR", None)
    log = str(ROOT / "tests/data/ref_dlc_paper.log")
    out = [subprocess.run([sys.executable, "-c", code, log], env=env, cwd=ROOT, capture_output=True, text=True,
                          check=True).stdout.strip() for _ in range(2)]
    assert "'cantools'" in out[0]        # first run: cantools parsed the DBC
    assert out[1] == "[]", out[1]
