"""Shared settings of the perception tests."""

import pytest
import torch

# The test machines share two cores between several processes: torch's OpenMP threads then
# spin against each other and small ops get ~50x slower. One intra-op thread is fastest here.
torch.set_num_threads(1)


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)
