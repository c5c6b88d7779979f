#!/usr/bin/env python3
"""Check ONNX files with the reference tools: `onnx.checker` and onnxruntime.

For each MODEL.onnx it runs `onnx.checker.check_model(full_check=True)`
(which includes shape inference), then feeds the inputs of the test vectors
in VECTORS.json (default: MODEL.json beside it) to onnxruntime and compares
its outputs with the expected ones (maximum absolute difference <= --tol,
default 1e-5). The JSON format is the one our Rust side and
`scripts/make_pytorch_fixture.py` write:

    {"input_name": "...", "output_name": "...",
     "inputs": [[...], ...], "outputs": [[...], ...]}

Usage:
    python3 scripts/check_onnx.py MODEL.onnx [VECTORS.json] [MODEL2.onnx ...]
    python3 scripts/check_onnx.py            # export our three design nets
                                             # with cargo, then check them all

Without arguments it runs, from the repository root,
    cargo test -p wrenchpilot-sitl --test onnx_export -- --ignored write_check_vectors
with WRENCHPILOT_ONNX_OUT set to a temporary directory, and checks every
.onnx written there, plus the PyTorch fixtures in tests/fixtures when present.

Run with any python3 >= 3.9: it creates its own virtual environment
(default /tmp/wrenchpilot-onnx-venv, override with WRENCHPILOT_ONNX_VENV),
installs onnx, onnxruntime and numpy there and re-runs itself inside it.
Exit status 0 when every file passes. Not part of the required test command.
"""

import json
import os
import subprocess
import sys
import tempfile
import venv
from pathlib import Path

VENV = Path(os.environ.get("WRENCHPILOT_ONNX_VENV", "/tmp/wrenchpilot-onnx-venv"))
PACKAGES = ["onnx", "onnxruntime", "numpy"]
ROOT = Path(__file__).resolve().parent.parent


def in_venv() -> bool:
    return Path(sys.prefix).resolve() == VENV.resolve()


def bootstrap() -> None:
    python = VENV / "bin" / "python"
    if not python.exists():
        print(f"creating venv {VENV}", flush=True)
        venv.create(VENV, with_pip=True)
    probe = subprocess.run([str(python), "-c", "import onnx, onnxruntime, numpy"], capture_output=True)
    if probe.returncode != 0:
        subprocess.check_call([str(python), "-m", "pip", "install", "--quiet", *PACKAGES])
    os.execv(str(python), [str(python), __file__, *sys.argv[1:]])


def pairs_from_args(args: list[str]) -> list[tuple[Path, Path]]:
    pairs = []
    i = 0
    while i < len(args):
        model = Path(args[i])
        if i + 1 < len(args) and args[i + 1].endswith(".json"):
            vectors = Path(args[i + 1])
            i += 2
        else:
            vectors = model.with_suffix(".json")
            i += 1
        pairs.append((model, vectors))
    return pairs


def export_with_cargo(out: Path) -> list[tuple[Path, Path]]:
    env = dict(os.environ, WRENCHPILOT_ONNX_OUT=str(out))
    cmd = ["cargo", "test", "-p", "wrenchpilot-sitl", "--test", "onnx_export", "--",
           "--ignored", "write_check_vectors"]
    print("$ " + " ".join(cmd), flush=True)
    subprocess.check_call(cmd, cwd=ROOT, env=env)
    pairs = [(p, p.with_suffix(".json")) for p in sorted(out.glob("*.onnx"))]
    fixtures = ROOT / "tests" / "fixtures"
    for name in ["pytorch_mlp.onnx", "pytorch_mlp_dynamo.onnx"]:
        if (fixtures / name).exists():
            pairs.append((fixtures / name, fixtures / "pytorch_mlp.json"))
    return pairs


def check(model_path: Path, vectors_path: Path, tol: float) -> bool:
    import numpy as np
    import onnx
    import onnxruntime as ort

    for path in (model_path, vectors_path):
        if not path.is_file():
            print(f"FAIL {model_path}: {path} does not exist")
            return False
    model = onnx.load(str(model_path))
    try:
        onnx.checker.check_model(model, full_check=True)
    except Exception as e:  # the checker raises several exception types
        print(f"FAIL {model_path}: onnx.checker: {e}")
        return False
    opset = {o.domain or "ai.onnx": o.version for o in model.opset_import}
    ops = sorted({n.op_type for n in model.graph.node})
    vectors = json.loads(vectors_path.read_text())
    session = ort.InferenceSession(str(model_path), providers=["CPUExecutionProvider"])
    x = np.asarray(vectors["inputs"], dtype=np.float32)
    expected = np.asarray(vectors["outputs"], dtype=np.float32)
    (y,) = session.run([vectors["output_name"]], {vectors["input_name"]: x})
    if y.shape != expected.shape:
        print(f"FAIL {model_path}: onnxruntime output shape {y.shape}, expected {expected.shape}")
        return False
    err = float(np.max(np.abs(y - expected)))
    ok = err <= tol
    print(f"{'ok  ' if ok else 'FAIL'} {model_path}: checker passed (ir {model.ir_version}, opset {opset}, "
          f"ops {ops}); onnxruntime {ort.__version__} on {len(x)} vectors: max |diff| {err:.3g} "
          f"(tol {tol:g})")
    return ok


def main() -> int:
    args = sys.argv[1:]
    tol = 1e-5
    if "--tol" in args:
        k = args.index("--tol")
        tol = float(args[k + 1])
        del args[k:k + 2]
    import onnx
    import onnxruntime
    print(f"onnx {onnx.__version__}, onnxruntime {onnxruntime.__version__}")
    if args:
        pairs = pairs_from_args(args)
        return 0 if all([check(m, v, tol) for m, v in pairs]) else 1
    with tempfile.TemporaryDirectory(prefix="wrenchpilot-onnx-check-") as tmp:
        pairs = export_with_cargo(Path(tmp))
        if not pairs:
            print("FAIL: cargo wrote no .onnx file")
            return 1
        return 0 if all([check(m, v, tol) for m, v in pairs]) else 1


if __name__ == "__main__":
    if in_venv():
        sys.exit(main())
    else:
        bootstrap()
