"""Writes the test policies of tests/onnx_runtime.rs into OUT_DIR, with expected outputs computed by numpy
(float64, not onnxruntime):

  mlp.onnx   float obs [batch, 5] -> Gemm -> Relu -> Gemm -> q [batch, 3]; metadata_props set.
  cnn.onnx   uint8 obs [batch, 10, 10, 4] -> Cast -> Transpose(NCHW) -> Conv 3x3 (8) -> Relu -> Flatten
             -> Gemm -> logits [batch, 6], plus ArgMax -> action int64 [batch].
  expected.json  inputs (flat, row-major) and expected outputs for batch 1 and batch 7 of each model.

Usage: python make_onnx_policies.py OUT_DIR
"""
import json
import sys

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

MLP_METADATA = {"fame.task": "minatar/breakout", "fame.learner": "meta", "fame.obs_shape": "[5]"}


def model(graph, metadata=None):
    m = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], producer_name="fame-tests")
    m.ir_version = 8
    for k, v in (metadata or {}).items():
        p = m.metadata_props.add()
        p.key, p.value = k, v
    onnx.checker.check_model(m, full_check=True)
    return m


def init(name, a):
    return numpy_helper.from_array(a.astype(np.float32), name)


def mlp(rng):
    w1 = rng.normal(0, 0.5, (5, 16)).astype(np.float32)
    b1 = rng.normal(0, 0.1, 16).astype(np.float32)
    w2 = rng.normal(0, 0.5, (16, 3)).astype(np.float32)
    b2 = rng.normal(0, 0.1, 3).astype(np.float32)
    g = helper.make_graph(
        [
            helper.make_node("Gemm", ["obs", "w1", "b1"], ["h"]),
            helper.make_node("Relu", ["h"], ["hr"]),
            helper.make_node("Gemm", ["hr", "w2", "b2"], ["q"]),
        ],
        "mlp",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", 5])],
        [helper.make_tensor_value_info("q", TensorProto.FLOAT, ["batch", 3])],
        [init("w1", w1), init("b1", b1), init("w2", w2), init("b2", b2)],
    )

    def ref(x):
        x = x.astype(np.float64)
        h = np.maximum(x @ w1.astype(np.float64) + b1, 0.0)
        return {"q": h @ w2.astype(np.float64) + b2}

    return model(g, MLP_METADATA), ref


def cnn(rng):
    wc = rng.normal(0, 0.1, (8, 4, 3, 3)).astype(np.float32)
    bc = rng.normal(0, 0.1, 8).astype(np.float32)
    wf = rng.normal(0, 0.05, (8 * 8 * 8, 6)).astype(np.float32)
    bf = rng.normal(0, 0.1, 6).astype(np.float32)
    g = helper.make_graph(
        [
            helper.make_node("Cast", ["obs"], ["x"], to=TensorProto.FLOAT),
            helper.make_node("Transpose", ["x"], ["xt"], perm=[0, 3, 1, 2]),
            helper.make_node("Conv", ["xt", "wc", "bc"], ["c"], kernel_shape=[3, 3]),
            helper.make_node("Relu", ["c"], ["cr"]),
            helper.make_node("Flatten", ["cr"], ["f"], axis=1),
            helper.make_node("Gemm", ["f", "wf", "bf"], ["logits"]),
            helper.make_node("ArgMax", ["logits"], ["action"], axis=1, keepdims=0),
        ],
        "cnn",
        [helper.make_tensor_value_info("obs", TensorProto.UINT8, ["batch", 10, 10, 4])],
        [
            helper.make_tensor_value_info("logits", TensorProto.FLOAT, ["batch", 6]),
            helper.make_tensor_value_info("action", TensorProto.INT64, ["batch"]),
        ],
        [init("wc", wc), init("bc", bc), init("wf", wf), init("bf", bf)],
    )

    def ref(obs):
        x = obs.astype(np.float64).transpose(0, 3, 1, 2)  # [b, 4, 10, 10]
        w = wc.astype(np.float64)
        c = np.empty((x.shape[0], 8, 8, 8))
        for i in range(8):
            for j in range(8):
                c[:, :, i, j] = np.einsum("bchw,ochw->bo", x[:, :, i : i + 3, j : j + 3], w) + bc
        f = np.maximum(c, 0.0).reshape(x.shape[0], -1)
        logits = f @ wf.astype(np.float64) + bf
        top2 = np.sort(logits, axis=1)[:, -2:]
        assert (top2[:, 1] - top2[:, 0] > 1e-3).all(), "near-tie in the test logits: change the seed"
        return {"logits": logits, "action": logits.argmax(axis=1)}

    return model(g, {"fame.task": "minatar/freeway"}), ref


def main(out_dir):
    rng = np.random.default_rng(20261213)
    expected = {}
    m, ref = mlp(rng)
    onnx.save(m, f"{out_dir}/mlp.onnx")
    cases = []
    for batch in (1, 7):
        x = rng.normal(0, 1, (batch, 5)).astype(np.float32)
        out = ref(x)
        cases.append({"batch": batch, "obs": x.ravel().tolist(), "q": out["q"].ravel().tolist()})
    expected["mlp"] = {"metadata": MLP_METADATA, "cases": cases}

    m, ref = cnn(rng)
    onnx.save(m, f"{out_dir}/cnn.onnx")
    cases = []
    for batch in (1, 7):
        obs = rng.integers(0, 4, (batch, 10, 10, 4), dtype=np.uint8)
        out = ref(obs)
        cases.append(
            {
                "batch": batch,
                "obs": obs.ravel().tolist(),
                "logits": out["logits"].ravel().tolist(),
                "action": out["action"].astype(np.int64).tolist(),
            }
        )
    expected["cnn"] = {"cases": cases}
    with open(f"{out_dir}/expected.json", "w") as f:
        json.dump(expected, f)


if __name__ == "__main__":
    main(sys.argv[1])
