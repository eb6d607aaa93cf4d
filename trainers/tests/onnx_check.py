"""Outside check of fame's ONNX export (run by trainers/tests/onnx_export.rs).

Usage: onnx_check.py CASE_DIR [CASE_DIR ...]

Each case directory holds what the Rust test wrote:
  model.onnx   the exported Q-network
  obs.bin      n observations, uint8, C order [n, H, W, C]
  q.bin        candle's Q-values, float32 little-endian, [n, A]
  case.json    {"name", "n", "obs_shape": [H, W, C], "actions", "producer_version", "metadata": {k: v},
                "networks": 1, or 2 for PT-DQN's sum of two Q-networks}

For every case: onnx's full checker (with shape inference), the model header (IR 8, opset 17, producer),
the declared inputs/outputs, ONNX Runtime at batch 1 and batch n against candle's values, greedy_action
against argmax, and the custom metadata. Prints one `ONNX_CHECK_OK <count>` line at the end.
"""

import json
import sys
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort

ABS_TOL = 1e-4
REL_TOL = 1e-4


def dims(value_info):
    out = []
    for d in value_info.type.tensor_type.shape.dim:
        out.append(d.dim_param if d.HasField("dim_param") else d.dim_value)
    return out


def check_case(case_dir: Path) -> str:
    case = json.loads((case_dir / "case.json").read_text())
    name, n, (h, w, c), a = case["name"], case["n"], case["obs_shape"], case["actions"]
    path = str(case_dir / "model.onnx")

    model = onnx.load(path)
    onnx.checker.check_model(model, full_check=True)
    assert model.ir_version == 8, model.ir_version
    assert [(o.domain, o.version) for o in model.opset_import] == [("", 17)], model.opset_import
    assert model.producer_name == "fame", model.producer_name
    assert model.producer_version == case["producer_version"], model.producer_version
    g = model.graph
    assert [i.name for i in g.input] == ["observation"], [i.name for i in g.input]
    assert g.input[0].type.tensor_type.elem_type == onnx.TensorProto.UINT8
    assert dims(g.input[0]) == ["batch", h, w, c], dims(g.input[0])
    assert [o.name for o in g.output] == ["q_values", "greedy_action"]
    assert g.output[0].type.tensor_type.elem_type == onnx.TensorProto.FLOAT
    assert dims(g.output[0]) == ["batch", a], dims(g.output[0])
    assert g.output[1].type.tensor_type.elem_type == onnx.TensorProto.INT64
    assert dims(g.output[1]) == ["batch"], dims(g.output[1])
    ops = [node.op_type for node in g.node]
    one_net = ["Conv", "Relu", "Flatten", "Gemm", "Relu", "Gemm"]
    # A Q-network, or PT-DQN's two on one cast of the observation, added.
    want_ops = {1: ["Cast", "Transpose"] + one_net + ["ArgMax"], 2: ["Cast", "Transpose"] + one_net * 2 + ["Add", "ArgMax"]}
    assert ops == want_ops[case.get("networks", 1)], ops
    # Shape inference agrees with the declared output shapes.
    inferred = onnx.shape_inference.infer_shapes(model, strict_mode=True)
    assert dims(inferred.graph.output[0]) == ["batch", a]

    obs = np.fromfile(case_dir / "obs.bin", dtype=np.uint8).reshape(n, h, w, c)
    want = np.fromfile(case_dir / "q.bin", dtype="<f4").reshape(n, a)
    assert set(np.unique(obs)) <= {0, 1}, "MinAtar observations are 0/1 bytes"

    sess = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
    q, greedy = sess.run(["q_values", "greedy_action"], {"observation": obs})
    assert q.shape == (n, a) and q.dtype == np.float32, (q.shape, q.dtype)
    assert greedy.shape == (n,) and greedy.dtype == np.int64, (greedy.shape, greedy.dtype)
    diff = np.abs(q - want)
    max_abs = float(diff.max())
    assert max_abs <= ABS_TOL, f"{name}: max |q_ort - q_candle| = {max_abs}"
    bad = diff > 1e-5 + REL_TOL * np.abs(want)
    assert not bad.any(), f"{name}: {int(bad.sum())} values outside the relative tolerance"
    assert (greedy == q.argmax(axis=1)).all(), f"{name}: greedy_action is not argmax(q_values)"
    # Against candle's argmax wherever the best two actions are not within the tolerance of each other.
    assert a >= 2, "a Q-network has at least two actions"
    top2 = np.sort(want, axis=1)[:, -2:]
    clear = (top2[:, 1] - top2[:, 0]) > 2 * ABS_TOL
    assert (greedy[clear] == want.argmax(axis=1)[clear]).all(), f"{name}: greedy_action differs from candle"

    q1, greedy1 = sess.run(None, {"observation": obs[:1]})
    assert q1.shape == (1, a) and greedy1.shape == (1,)
    assert float(np.abs(q1[0] - want[0]).max()) <= ABS_TOL
    assert np.abs(q1[0] - q[0]).max() <= 1e-5, "batch 1 and batch n disagree on the first observation"

    meta = sess.get_modelmeta()
    custom = dict(meta.custom_metadata_map)
    assert custom == case["metadata"], f"{name}: metadata {custom} != {case['metadata']}"
    assert meta.producer_name == "fame"
    net = json.loads(custom["fame:network"])
    assert (net["height"], net["width"], net["channels"], net["actions"]) == (h, w, c, a), net
    assert json.loads(custom["fame:observation_shape"]) == [h, w, c]
    assert int(custom["fame:actions"]) == a
    assert set(json.loads(custom["fame:outputs"])) == {"q_values", "greedy_action"}
    return f"onnx_check case {name}: n={n} obs=[{h},{w},{c}] actions={a} max_abs_diff={max_abs:.3g} clear_argmax={int(clear.sum())}"


def main(argv):
    if len(argv) < 2:
        print(__doc__, file=sys.stderr)
        return 2
    for d in argv[1:]:
        print(check_case(Path(d)))
    print(f"ONNX_CHECK_OK {len(argv) - 1}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
