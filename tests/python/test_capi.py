"""The C ABI as a C user links it: ``cc -Icrates/grf-infer/include prog.c
target/release/libgrf_infer.so`` (the library ``scripts/setup`` builds), its estimates equal to
``grf_rs.Estimator.update`` on the same rows, and open on a missing path NULL with a message."""

from __future__ import annotations

import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch
from grf_train import weights

grf_rs = pytest.importorskip("grf_rs")

ROOT = Path(__file__).resolve().parents[2]
LIB = ROOT / "target" / "release" / "libgrf_infer.so"
PROG = ROOT / "crates" / "grf-infer" / "c" / "capi_test.c"


@pytest.fixture(scope="module")
def prog(tmp_path_factory: pytest.TempPathFactory) -> Path:
    if shutil.which("cc") is None:
        pytest.skip("no C compiler (cc) on this machine")
    assert LIB.exists(), f"{LIB} missing: scripts/setup builds it (cargo build --release -p grf-infer --lib)"
    exe = tmp_path_factory.mktemp("capi") / "prog"
    # The acceptance form, run from the repository root, plus -o and -lm.
    subprocess.run(["cc", "-Icrates/grf-infer/include", str(PROG.relative_to(ROOT)),
                    str(LIB.relative_to(ROOT)), "-lm", "-o", str(exe)], cwd=ROOT, check=True)
    return exe


def rows(n: int = 800) -> np.ndarray:
    t = np.arange(n) * 1e-3
    w = 2 * math.pi * 1.5
    x = np.column_stack([1.0 + 0.2 * np.sin(w * t), -2.1 - 0.4 * np.sin(w * t), 0.2 * w * np.cos(w * t),
                         -0.4 * w * np.cos(w * t), -0.7 + 0.3 * np.sin(w * t), 3.4 + np.sin(w * t)])
    x[500, 2] = np.nan  # a bad sample: a negative status, and the estimator holds over it
    return x


@pytest.mark.parametrize("with_bridge", [False, True])
def test_c_program_gives_the_numbers_of_estimator_update(tmp_path: Path, prog: Path,
                                                         with_bridge: bool) -> None:
    torch.manual_seed(5)
    model = weights.save_model(tmp_path / "m.safetensors", stage1=weights.Mlp([14, 16, 16, 1]),
                               bridge=weights.Mlp([20, 8, 1]) if with_bridge else None)
    x = rows()
    data = tmp_path / "rows.csv"
    data.write_text("".join(",".join(repr(float(v)) for v in r) + "\n" for r in x))
    run = subprocess.run([str(prog), str(model), str(data)], cwd=ROOT, capture_output=True,
                         text=True, check=True)
    lines = run.stdout.splitlines()
    assert lines[0].startswith("missing: ") and "grf-model.safetensors" in lines[0]
    est, full = grf_rs.Estimator(str(model)), grf_rs.Estimator(str(model))
    assert len(lines) == len(x) + 2
    for i, (line, r) in enumerate(zip(lines[1:], x, strict=False)):
        status, value = line.split()
        s1, bridged, valid = est.update(*r)
        warm = full.update_full(*r)["warm"]
        want = bridged if with_bridge else s1
        if not valid:
            assert int(status) < 0 and math.isnan(float(value)), (i, line)
            continue
        assert float(value) == want, (i, line, want)
        assert int(status) == (0 if warm else 1), (i, line)
    assert {ln.split()[0] for ln in lines[1:-1]} == {"0", "1", "-2"}
    assert lines[-1].startswith("reset: ")
    est.reset()
    assert float(lines[-1].split()[-1]) == est.update(*x[0])[1 if with_bridge else 0]
