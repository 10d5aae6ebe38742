"""``torch_threads``: the block runs with the asked thread count and the caller's comes back."""

from __future__ import annotations

import pytest
import torch

from asa_plugin.training.threads import torch_threads


@pytest.fixture
def two_threads():
    previous = torch.get_num_threads()
    torch.set_num_threads(2)
    yield
    torch.set_num_threads(previous)


def test_sets_the_count_inside_and_restores_it_after(two_threads):
    with torch_threads(1):
        assert torch.get_num_threads() == 1
    assert torch.get_num_threads() == 2


def test_restores_the_count_when_the_block_raises(two_threads):
    with pytest.raises(RuntimeError), torch_threads(1):
        raise RuntimeError("boom")
    assert torch.get_num_threads() == 2


@pytest.mark.parametrize("n", [None, 0])
def test_none_or_zero_leaves_the_setting_alone(two_threads, n):
    with torch_threads(n):
        assert torch.get_num_threads() == 2
    assert torch.get_num_threads() == 2
