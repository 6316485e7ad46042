"""The service loop's input queue (services.common._Intake) and the train-key table of
railgrip.io.keys.parse_train_key: bounds, order, and answers equal to the uncached split."""

from __future__ import annotations

import queue

import pytest
from railgrip.services.common import _Intake

from railgrip.errors import MessageError
from railgrip.io import keys


def test_intake_is_fifo_and_bounded_by_its_count():
    q = _Intake(3)
    for i in range(3):
        q.put_nowait(i)
    assert q.qsize() == 3
    with pytest.raises(queue.Full):
        q.put_nowait(3)
    with pytest.raises(queue.Full):
        q.put(3, timeout=0.0)
    assert q.qsize() == 3  # a refused item is not counted
    assert q.get(timeout=0.0) == 0
    q.put(3, timeout=0.0)  # room again
    assert [q.get(timeout=0.0) for _ in range(3)] == [1, 2, 3]
    assert q.qsize() == 0
    with pytest.raises(queue.Empty):
        q.get(timeout=0.0)


def test_a_key_split_from_the_table_equals_the_split():
    key = "railgrip/f1/train/T-7/creep"
    first = keys.parse_train_key(key)
    assert first == keys._parse_train_key(key) == ("f1", "T-7", "creep")
    assert keys.parse_train_key(key) is first  # answered from the table
    for bad in ("railgrip/f1/train/*/creep", "railgrip/f1/train/T 7/creep", "x/y"):
        for _ in range(2):  # a refused key is refused every time (never in the table)
            with pytest.raises(MessageError) as exc:
                keys.parse_train_key(bad)
            assert exc.value.reason == "bad_key"
        assert bad not in keys._PARSED


def test_the_key_table_stays_bounded(monkeypatch):
    monkeypatch.setattr(keys, "_PARSED", {})
    monkeypatch.setattr(keys, "_PARSED_MAX", 50)
    for i in range(175):
        tk = keys.parse_train_key(f"railgrip/f/train/t{i}/sensors")
        assert tk.train == f"t{i}"
        assert len(keys._PARSED) <= 50
