"""What a result records about where it came from."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from acpstudy.provenance import collect_provenance


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/cpuinfo")
def test_a_result_names_the_cpu_and_the_instruction_set_torch_runs_on() -> None:
    import torch

    p = collect_provenance().to_dict()
    lines = Path("/proc/cpuinfo").read_text().splitlines()
    model = next(line.split(":", 1)[1].strip() for line in lines if line.startswith("model name"))
    # the same revision, versions and seeds trained other weights on another machine
    assert p["cpu"] == f"{model} (torch {torch.backends.cpu.get_cpu_capability()})"
    assert p["versions"]["torch"] and p["torch_threads"] >= 1
