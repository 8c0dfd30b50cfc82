import pytest
import torch


@pytest.fixture(autouse=True)
def _one_thread():
    # torch's intra-op threads fight MuJoCo's for two cores; one is faster and steadier
    torch.set_num_threads(1)


def _assert_same_weights(a, b, names=("actor", "critic")):
    """Every tensor of the named modules (an algorithm's ``modules``, or two modules) bit-identical."""
    pairs = [(a, b)] if isinstance(a, torch.nn.Module) else [(a[n], b[n]) for n in names]
    for ma, mb in pairs:
        sa, sb = ma.state_dict(), mb.state_dict()
        assert sa.keys() == sb.keys()
        for key in sa:
            assert torch.equal(sa[key], sb[key]), key


@pytest.fixture
def same_weights():
    """``same_weights(a, b)``: the exact-resume check of two runs' modules."""
    return _assert_same_weights
