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


@pytest.fixture
def local_ray():
    """A local Ray cluster of 2 CPUs for one test, shut down after it; the test is skipped, with the
    reason, where Ray is missing or cannot start. The workers get this process's ``sys.path``: they
    unpickle the tests' env factories and policies (as a cluster needs the user's code)."""
    import os
    import sys

    from torchrl_dexgrasp.runners.collectors import ray_available

    why = ray_available()
    if why is not None:
        pytest.skip(why)
    import ray

    try:
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, ignore_reinit_error=True,
                 runtime_env={"env_vars": {"PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}})
    except Exception as err:  # noqa: BLE001 (any reason Ray cannot start here is a reason to skip)
        pytest.skip(f"a local Ray cluster does not start here: {type(err).__name__}: {err}")
    yield ray
    ray.shutdown()
