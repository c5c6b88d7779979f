#!/usr/bin/env python3
"""Make tests/fixtures/pytorch_mlp.onnx and tests/fixtures/pytorch_mlp.json.

A small allocation-shaped net, nn.Sequential(Linear(6, 16), LeakyReLU(0.01),
Linear(16, 4)), with a fixed seed, exported by PyTorch's own ONNX exporter
(the legacy TorchScript one, dynamo=False) with input `wrench_command`,
output `thrust` and a named batch dimension. The JSON holds the weights'
test vectors: inputs and PyTorch's outputs, which `tests/policy_pytorch.rs`
compares with what tract computes from the ONNX file.

To get the layout PyTorch users usually hand us (MatMul + Add rather than
Gemm, with the Constant/Unsqueeze/Squeeze glue the exporter adds), the
Linear layers run on a 3-D view `[batch, 1, 6]` of the 2-D input (for 3-D
inputs nn.Linear exports as MatMul + Add), squeezed back to `[batch, 4]`.
The node types actually produced are printed and stored in the JSON.

It also writes tests/fixtures/pytorch_mlp_dynamo.onnx: the same weights
(the plain nn.Sequential on the 2-D input) through the torch.export-based
exporter that is PyTorch's default since 2.9 (Gemm layout, a newer IR and
opset); the same JSON vectors apply to it.

Usage:  python3 scripts/make_pytorch_fixture.py [OUT_DIR]
        (OUT_DIR defaults to tests/fixtures next to this script's parent)

Run with any python3 >= 3.9: it creates its own virtual environment
(default /tmp/wrenchpilot-pytorch-venv, override with WRENCHPILOT_VENV) and
installs torch (the PyPI wheel: a CUDA build with its nvidia-* wheels, some
3 GB, which runs on CPU without a GPU), onnx, onnxscript and numpy there,
then re-runs itself inside it. Not part of the required test command; the outputs are committed.
"""

import json
import os
import subprocess
import sys
import venv
from pathlib import Path

VENV = Path(os.environ.get("WRENCHPILOT_VENV", "/tmp/wrenchpilot-pytorch-venv"))
PACKAGES = ["torch", "onnx", "onnxscript", "numpy"]
SEED = 20240607
ROOT = Path(__file__).resolve().parent.parent


def in_venv() -> bool:
    return Path(sys.prefix).resolve() == VENV.resolve()


def bootstrap() -> None:
    python = VENV / "bin" / "python"
    if not python.exists():
        print(f"creating venv {VENV}", flush=True)
        venv.create(VENV, with_pip=True)
    probe = subprocess.run([str(python), "-c", "import torch, onnx, onnxscript, numpy"], capture_output=True)
    if probe.returncode != 0:
        subprocess.check_call([str(python), "-m", "pip", "install", "--quiet", *PACKAGES])
    os.execv(str(python), [str(python), __file__, *sys.argv[1:]])


def main() -> None:
    import numpy as np
    import onnx
    import torch
    from torch import nn

    out_dir = Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "tests" / "fixtures"
    out_dir.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(SEED)

    class AllocationNet(nn.Module):
        """Linear(6,16) → LeakyReLU(0.01) → Linear(16,4) on a [batch, 1, 6] view."""

        def __init__(self) -> None:
            super().__init__()
            self.net = nn.Sequential(nn.Linear(6, 16), nn.LeakyReLU(0.01), nn.Linear(16, 4))

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            return self.net(x.unsqueeze(1)).squeeze(1)

    model = AllocationNet().eval()
    example = torch.randn(3, 6)
    onnx_path = out_dir / "pytorch_mlp.onnx"
    torch.onnx.export(
        model,
        (example,),
        str(onnx_path),
        input_names=["wrench_command"],
        output_names=["thrust"],
        dynamic_axes={"wrench_command": {0: "batch"}, "thrust": {0: "batch"}},
        opset_version=17,
        dynamo=False,
    )
    proto = onnx.load(str(onnx_path))
    onnx.checker.check_model(proto, full_check=True)
    ops = [n.op_type for n in proto.graph.node]
    print(f"wrote {onnx_path} ({onnx_path.stat().st_size} bytes), producer "
          f"{proto.producer_name} {proto.producer_version}, opset "
          f"{proto.opset_import[0].version}, nodes: {ops}")

    dynamo_path = out_dir / "pytorch_mlp_dynamo.onnx"
    torch.onnx.export(
        model.net,
        (example,),
        str(dynamo_path),
        input_names=["wrench_command"],
        output_names=["thrust"],
        dynamic_shapes=({0: torch.export.Dim("batch")},),
        dynamo=True,
        external_data=False,
    )
    dynamo_proto = onnx.load(str(dynamo_path))
    onnx.checker.check_model(dynamo_proto, full_check=True)
    dynamo_ops = [n.op_type for n in dynamo_proto.graph.node]
    print(f"wrote {dynamo_path} ({dynamo_path.stat().st_size} bytes), IR "
          f"{dynamo_proto.ir_version}, opset {dynamo_proto.opset_import[0].version}, "
          f"nodes: {dynamo_ops}")

    generator = torch.Generator().manual_seed(SEED + 1)
    inputs = torch.rand(16, 6, generator=generator) * 4.0 - 2.0
    with torch.no_grad():
        outputs = model(inputs)
        assert torch.equal(outputs, model.net(inputs)), "the two exported forms must agree"
    vectors = {
        "source": "scripts/make_pytorch_fixture.py",
        "torch_version": torch.__version__,
        "onnx_ops": ops,
        "dynamo_onnx_ops": dynamo_ops,
        "input_name": "wrench_command",
        "output_name": "thrust",
        "inputs": np.asarray(inputs, dtype=np.float32).tolist(),
        "outputs": np.asarray(outputs, dtype=np.float32).tolist(),
    }
    json_path = out_dir / "pytorch_mlp.json"
    json_path.write_text(json.dumps(vectors, indent=1) + "\n")
    print(f"wrote {json_path}")


if __name__ == "__main__":
    if in_venv():
        main()
    else:
        bootstrap()
