"""What every result file records: commit, versions, machine (see torchrl_dexgrasp.utils.logging)."""

from torchrl_dexgrasp.utils.logging import run_metadata

__all__ = ["run_metadata"]
