"""Settings read from SALIENCE_* variables."""

from __future__ import annotations

import pytest

from workers.config import available_cores, job_threads, load_settings


def test_job_threads_default_to_the_available_cores(monkeypatch):
    monkeypatch.delenv("SALIENCE_THREADS", raising=False)
    assert job_threads() == available_cores() >= 1
    monkeypatch.setenv("SALIENCE_THREADS", "3")
    assert job_threads() == 3


@pytest.mark.parametrize("raw", ["abc", "0", "-2", "1.5"])
def test_a_bad_thread_count_is_a_clear_error_at_start(raw, monkeypatch, tmp_path):
    monkeypatch.setenv("SALIENCE_THREADS", raw)
    with pytest.raises(ValueError, match="SALIENCE_THREADS"):
        job_threads()
    with pytest.raises(ValueError, match="SALIENCE_THREADS"):
        load_settings(tmp_path)
