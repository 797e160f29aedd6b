"""``train --precision auto``: bf16-mixed only where the hardware runs bf16 natively."""

from __future__ import annotations

import pytest
import torch

from int2planner.errors import InputError
from int2planner.training.train import (
    TrainConfig,
    auto_precision,
    cpu_flags,
    resolve_precision,
)

# flags of real CPUs (abridged /proc/cpuinfo lines)
SAPPHIRE_RAPIDS = "fpu sse2 avx2 avx512f avx512_bf16 amx_bf16 amx_tile amx_int8"
COOPER_LAKE = "fpu sse2 avx2 avx512f avx512_bf16"
ZEN3 = "fpu sse2 avx2 fma"
ICE_LAKE = "fpu sse2 avx2 avx512f avx512_vnni"


@pytest.mark.parametrize(
    ("device", "cuda_bf16", "flags", "expected"),
    [
        ("cpu", False, SAPPHIRE_RAPIDS, "bf16-mixed"),  # AMX
        ("cpu", False, COOPER_LAKE, "bf16-mixed"),  # AVX512_BF16
        ("cpu", False, "amx_bf16", "bf16-mixed"),
        ("cpu", False, ZEN3, "32-true"),  # bf16 emulated: slower than fp32
        ("cpu", False, ICE_LAKE, "32-true"),  # AVX-512 without bf16
        ("cpu", False, "", "32-true"),  # no /proc/cpuinfo
        ("cpu", True, ZEN3, "32-true"),  # a GPU's bf16 does not count on the CPU
        ("cuda", True, ZEN3, "bf16-mixed"),  # Ampere and newer
        ("cuda", False, SAPPHIRE_RAPIDS, "32-true"),  # an older GPU: the CPU's AMX does not count
        ("mps", True, SAPPHIRE_RAPIDS, "32-true"),
    ],
)
def test_auto_precision_known_answers(device, cuda_bf16, flags, expected):
    assert auto_precision(device, cuda_bf16=cuda_bf16, cpu_flags=frozenset(flags.split())) == expected


def test_cpu_flags_reads_the_flags_line(tmp_path):
    info = tmp_path / "cpuinfo"
    info.write_text(
        "processor\t: 0\nvendor_id\t: GenuineIntel\nflags\t\t: fpu avx2 amx_bf16\nbugs\t\t: spectre_v1\n"
        "processor\t: 1\nflags\t\t: fpu avx2 amx_bf16\n"
    )
    assert cpu_flags(info) == {"fpu", "avx2", "amx_bf16"}
    assert cpu_flags(tmp_path / "absent") == frozenset()


def test_explicit_precisions_are_kept_and_auto_picks_one():
    assert resolve_precision("32-true", "cpu") == ("32-true", "as given")
    assert resolve_precision("bf16-mixed", "cpu") == ("bf16-mixed", "as given")
    chosen, why = resolve_precision("auto", "cpu")
    flags = cpu_flags()
    assert chosen == auto_precision("cpu", cpu_flags=flags) and why.startswith("auto: the CPU has")


def test_train_config_defaults_to_auto_and_refuses_unknown(tmp_path):
    cfg = TrainConfig(data=tmp_path, out=tmp_path / "run")
    assert cfg.precision == "auto" and cfg.accelerator == "auto"
    with pytest.raises(InputError, match="--precision fp8"):
        TrainConfig(data=tmp_path, out=tmp_path / "run", precision="fp8")


def test_train_prints_the_chosen_precision(tmp_path, capsys):
    """The CLI prints its choice before the data is read (here: a missing dataset, exit 2)."""
    from int2planner.cli import main

    rc = main(["train", "--data", str(tmp_path / "none"), "--out", str(tmp_path / "run"), "--quiet"])
    out = capsys.readouterr().out
    assert rc == 2
    if torch.cuda.is_available():
        assert "precision: " in out and "(auto: the GPU" in out
    else:
        assert f"precision: {auto_precision('cpu', cpu_flags=cpu_flags())} (auto: the CPU has" in out
