"""Fixtures for the Rust model-load failure tests (tests/fixtures/), built with the onnx helper API.

    /root/.venvs/torch/bin/python train/make_fixtures.py

- corrupt.onnx        : bytes that are not a protobuf ModelProto
- wrong_contract.onnx : tiny valid IFST-shaped model whose metadata says wysiwyd.contract = wysiwyd-v0
- wrong_inputs.onnx   : tiny valid model, contract wysiwyd-v1, model ifst, but input `points`
                        instead of `xyz` and `bin` as float32 instead of int64
"""

from __future__ import annotations

import os

import onnx
from onnx import TensorProto, helper

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
OUT = os.path.join(ROOT, "tests", "fixtures")


def ifst_like(input_overrides: dict[str, tuple[str, int]], meta: dict[str, str]) -> onnx.ModelProto:
    """A graph with IFST's signature whose output is ReduceSum(valid * 0) broadcast: fg_logit [B,P]."""
    specs = [
        ("xyz", TensorProto.FLOAT, ["B", "P", 3]),
        ("uv", TensorProto.FLOAT, ["B", "P", 2]),
        ("bin", TensorProto.INT64, ["B", "P"]),
        ("nbr", TensorProto.INT64, ["B", "P", 16]),
        ("valid", TensorProto.FLOAT, ["B", "P"]),
        ("prior", TensorProto.FLOAT, ["B", 4]),
    ]
    inputs = []
    for name, dt, shape in specs:
        if name in input_overrides:
            name, dt = input_overrides[name]
        inputs.append(helper.make_tensor_value_info(name, dt, shape))
    zero = helper.make_tensor("zero", TensorProto.FLOAT, [], [0.0])
    nodes = [helper.make_node("Mul", ["valid", "zero"], ["fg_logit"])]
    out = helper.make_tensor_value_info("fg_logit", TensorProto.FLOAT, ["B", "P"])
    graph = helper.make_graph(nodes, "fixture", inputs, [out], initializer=[zero])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], producer_name="wysiwyd-fixtures")
    model.ir_version = 8
    for k, v in meta.items():
        model.metadata_props.add(key=k, value=v)
    onnx.checker.check_model(model, full_check=True)
    return model


def main():
    os.makedirs(OUT, exist_ok=True)
    with open(os.path.join(OUT, "corrupt.onnx"), "wb") as f:
        f.write(b"\x00\xffthis is not an onnx model\xde\xad\xbe\xef" * 4)
    base = {"wysiwyd.model": "ifst", "wysiwyd.weights": "untrained", "wysiwyd.hparams": "{}"}
    onnx.save(ifst_like({}, {"wysiwyd.contract": "wysiwyd-v0", **base}), os.path.join(OUT, "wrong_contract.onnx"))
    wrong = {"xyz": ("points", TensorProto.FLOAT), "bin": ("bin", TensorProto.FLOAT)}
    onnx.save(ifst_like(wrong, {"wysiwyd.contract": "wysiwyd-v1", **base}), os.path.join(OUT, "wrong_inputs.onnx"))
    for n in sorted(os.listdir(OUT)):
        print(n, os.path.getsize(os.path.join(OUT, n)))


if __name__ == "__main__":
    main()
