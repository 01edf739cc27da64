"""Test helper for the learning tests: run torch single-threaded.

The learning tests solve small problems; on a shared 2-core machine torch's OpenMP threads then spin against
other processes and a 1 s test takes 100 s. One thread is faster for these sizes and restores afterwards.
"""

import pytest
import torch


@pytest.fixture(autouse=True, scope="module")
def one_torch_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
