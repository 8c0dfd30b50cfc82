import pytest
import torch


@pytest.fixture(autouse=True)
def _one_thread():
    # torch's intra-op threads fight MuJoCo's for two cores; one is faster and steadier
    torch.set_num_threads(1)
