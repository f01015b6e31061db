"""Tests for jamrl.cli.common: what the commands share."""

from __future__ import annotations

import pytest
import torch

from jamrl.cli.common import one_torch_thread


@pytest.fixture
def threads() -> object:
    before = torch.get_num_threads()
    yield before
    torch.set_num_threads(before)


def test_a_command_runs_torch_on_one_thread(threads: int, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    torch.set_num_threads(2)
    one_torch_thread()
    assert torch.get_num_threads() == 1


def test_omp_num_threads_says_otherwise(threads: int, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("OMP_NUM_THREADS", "2")
    torch.set_num_threads(2)
    one_torch_thread()
    assert torch.get_num_threads() == 2
