"""ONNX export (the contract's graphs, the LSTM's recurrent state in and out), the checks on the
exported graph, parity vectors, and files written whole (docs/models.md, "ONNX contract")."""
from __future__ import annotations

import io
import json
import os
import tempfile
from pathlib import Path

import numpy as np
import torch

from .common import FIXED_FRAMES, OPSET, PARITY_TOLERANCE, TrainError
from .data import Dataset, inputs_for
from .models import Probabilities

_UMASK = os.umask(0)
os.umask(_UMASK)


def atomic_write(path: Path, data: bytes):
    """Writes to a temporary name in the same folder, then renames: never a half-written file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, 0o666 & ~_UMASK)  # mkstemp makes 0600; give the file the usual permissions
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def export_onnx(model, kind: str) -> bytes:
    """The legacy (TorchScript) exporter at opset 17: dynamic batch, and dynamic time for the LSTM."""
    wrapped = Probabilities(model).eval()
    if kind == "cnn_lstm":
        args = (torch.zeros(2, FIXED_FRAMES, 4),)
        names = ["features"]
        axes = {"features": {0: "batch"}, "probabilities": {0: "batch"}}
    else:
        args = (torch.zeros(2, 9, 4), torch.ones(2, 9))
        names = ["features", "mask"]
        axes = {"features": {0: "batch", 1: "time"}, "mask": {0: "batch", 1: "time"},
                "probabilities": {0: "batch"}}
    buf = io.BytesIO()
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the LSTM-with-batch_first note is expected
        torch.onnx.export(wrapped, args, buf, input_names=names, output_names=["probabilities"],
                          dynamic_axes=axes, opset_version=OPSET, do_constant_folding=True, dynamo=False)
    return buf.getvalue()


LSTM_STATE_INPUTS = ["state_h", "state_c"]
LSTM_STATE_OUTPUTS = ["state_h_out", "state_c_out"]


def add_lstm_state(data: bytes) -> bytes:
    """The LSTM graph with its recurrent state as inputs and outputs, so the service can answer a
    partial by feeding only the frames since its last call: `state_h`/`state_c` ([1, batch, H],
    zeros for a fresh transport) become the LSTM's initial state, and `state_h_out`/`state_c_out`
    are the state after the last frame given (padding included: use them with unpadded input).
    The weights and every other node stay as exported, so the probabilities are unchanged."""
    import onnx
    from onnx import helper, TensorProto
    m = onnx.load_from_string(data)
    g = m.graph
    if any(i.name in LSTM_STATE_INPUTS for i in g.input):
        return data
    lstms = [n for n in g.node if n.op_type == "LSTM"]
    if len(lstms) != 1:
        raise TrainError(f"expected one LSTM node in the graph, found {len(lstms)}")
    lstm = lstms[0]
    hidden = next(a.i for a in lstm.attribute if a.name == "hidden_size")
    while len(lstm.input) < 7:
        lstm.input.append("")
    lstm.input[5], lstm.input[6] = LSTM_STATE_INPUTS
    while len(lstm.output) < 3:
        lstm.output.append("")
    for k, (out, name) in enumerate(zip(lstm.output[1:3], LSTM_STATE_OUTPUTS)):
        if not out:
            lstm.output[k + 1] = out = f"{name}_raw"
        g.node.append(helper.make_node("Identity", [out], [name], name=f"/state/{name}"))
    for name in LSTM_STATE_INPUTS:
        g.input.append(helper.make_tensor_value_info(name, TensorProto.FLOAT, [1, "batch", hidden]))
    for name in LSTM_STATE_OUTPUTS:
        g.output.append(helper.make_tensor_value_info(name, TensorProto.FLOAT, [1, "batch", hidden]))
    # The zero initial state the exporter built is now unused: drop dead nodes until none are left.
    while True:
        used = {i for n in g.node for i in n.input} | {o.name for o in g.output}
        dead = [n for n in g.node if not any(o in used for o in n.output if o)]
        if not dead:
            break
        for n in dead:
            g.node.remove(n)
    return m.SerializeToString()


def exact_log1p_graph(data: bytes) -> tuple:
    """A graph exported before `log1p_exact` with its Log(1 + x) nodes rewritten to the same form
    (log(u) * x / (u - 1), x where u = 1 + x rounds to 1), and how many it rewrote. The weights
    and every other node stay; the probabilities move towards PyTorch's (`torch.log1p`)."""
    import onnx
    from onnx import helper, numpy_helper
    m = onnx.load_from_string(data)
    g = m.graph
    consts = {n.output[0]: numpy_helper.to_array(n.attribute[0].t) for n in g.node
              if n.op_type == "Constant" and n.attribute and n.attribute[0].name == "value"}
    consts.update({i.name: numpy_helper.to_array(i) for i in g.initializer})
    producer = {o: n for n in g.node for o in n.output}
    rewritten = 0
    nodes = list(g.node)
    for log in nodes:
        add = producer.get(log.input[0]) if log.op_type == "Log" else None
        if add is None or add.op_type != "Add":
            continue
        if any(n.op_type == "Sub" and n.input[0] == add.output[0] for n in nodes):
            continue  # already the exact form (exported from `log1p_exact`)
        one = [k for k, name in enumerate(add.input) if name in consts and np.all(consts[name] == 1)]
        if len(one) != 1:
            continue
        x, one_name, u = add.input[1 - one[0]], add.input[one[0]], add.output[0]
        p = f"{log.name}/exact"
        zero = helper.make_tensor(f"{p}/zero", onnx.TensorProto.FLOAT, [], [0.0])
        g.initializer.append(zero)
        extra = [
            helper.make_node("Sub", [u, one_name], [f"{p}/d"], name=f"{p}/Sub"),
            helper.make_node("Equal", [f"{p}/d", zero.name], [f"{p}/exact1"], name=f"{p}/Equal"),
            helper.make_node("Log", [u], [f"{p}/log"], name=f"{p}/Log"),
            helper.make_node("Div", [x, f"{p}/d"], [f"{p}/ratio"], name=f"{p}/Div"),
            helper.make_node("Mul", [f"{p}/log", f"{p}/ratio"], [f"{p}/scaled"], name=f"{p}/Mul"),
            helper.make_node("Where", [f"{p}/exact1", x, f"{p}/scaled"], [log.output[0]], name=f"{p}/Where"),
        ]
        at = list(g.node).index(log)
        g.node.remove(log)
        for k, n in enumerate(extra):
            g.node.insert(at + k, n)
        rewritten += 1
    return (m.SerializeToString() if rewritten else data), rewritten


def check_onnx_graph(data: bytes, kind: str):
    """The graph is valid ONNX with the contract's names and symbolic batch (and time) axes."""
    import onnx
    m = onnx.load_from_string(data)
    onnx.checker.check_model(m)
    ins = {i.name: [d.dim_param or d.dim_value for d in i.type.tensor_type.shape.dim] for i in m.graph.input}
    outs = {o.name: [d.dim_param or d.dim_value for d in o.type.tensor_type.shape.dim] for o in m.graph.output}
    if kind == "cnn_lstm":
        want_in = {"features": ["batch", FIXED_FRAMES, 4]}
        want_out = {"probabilities": ["batch", 2]}
    else:
        units = {d for k in LSTM_STATE_INPUTS for d in ins.get(k, [None, None, None])[2:]}
        unit = units.pop() if len(units) == 1 else None
        want_in = {"features": ["batch", "time", 4], "mask": ["batch", "time"],
                   **{k: [1, "batch", unit] for k in LSTM_STATE_INPUTS}}
        want_out = {"probabilities": ["batch", 2], **{k: [1, "batch", unit] for k in LSTM_STATE_OUTPUTS}}
    if ins != want_in:
        raise TrainError(f"exported {kind} inputs are {ins}, expected {want_in}")
    if outs != want_out:
        raise TrainError(f"exported {kind} outputs are {outs}, expected {want_out}")


def with_zero_state(sess, feeds: dict) -> dict:
    """The feeds plus a zero LSTM state for a graph that takes it (a transport from its start)."""
    out = dict(feeds)
    batch = feeds["features"].shape[0]
    for i in sess.get_inputs():
        if i.name in LSTM_STATE_INPUTS:
            out[i.name] = np.zeros((1, batch, i.shape[2]), np.float32)
    return out


def ort_session(model):
    """An ONNX Runtime session as the service runs one (CPU, one thread); `model`: the graph's
    bytes or its path."""
    import onnxruntime as ort
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    return ort.InferenceSession(model if isinstance(model, bytes) else str(model), sess_options=so,
                                providers=["CPUExecutionProvider"])


def check_lstm_steps(onnx_bytes: bytes, x: np.ndarray, steps=(1, 2, 5)) -> float:
    """Feeding a sequence in pieces, the state carried from piece to piece, gives the answer of
    one call on the whole prefix; the largest difference over the pieces' ends."""
    sess = ort_session(onnx_bytes)
    unit = sess.get_inputs()[2].shape[2]
    worst = 0.0
    t_all = x.shape[1]
    for step in steps:
        h = np.zeros((1, 1, unit), np.float32)
        c = np.zeros((1, 1, unit), np.float32)
        t = 0
        while t < t_all:
            piece = x[:, t:t + step]
            t += piece.shape[1]
            p, h, c = sess.run(None, {"features": piece, "mask": np.ones(piece.shape[:2], np.float32),
                                      "state_h": h, "state_c": c})
            zero = np.zeros((1, 1, unit), np.float32)
            whole = sess.run(["probabilities"], {"features": x[:, :t], "mask": np.ones((1, t), np.float32),
                                                 "state_h": zero, "state_c": zero})[0]
            worst = max(worst, float(np.max(np.abs(p - whole))))
    if worst > PARITY_TOLERANCE:
        raise TrainError(f"the LSTM fed in pieces differs from one call by {worst:.3g} (> {PARITY_TOLERANCE})")
    return worst


def parity_cases(ds: Dataset, source: str, kind: str, seed: int) -> list:
    """Inputs for the parity vectors: real rows of the dataset, batch 1 and batch 64, and for the
    LSTM several unpadded lengths below 132 plus padded batches."""
    inp = inputs_for(ds, source, kind)
    ok_rows = np.flatnonzero(inp.ok)
    rng = np.random.default_rng(seed)
    pick = lambda k: ok_rows[rng.choice(len(ok_rows), size=k, replace=len(ok_rows) < k)]
    cases = []
    if kind == "cnn_lstm":
        r1 = pick(1)
        cases.append(("batch1", inp.x[r1]))
        r64 = pick(64)
        cases.append(("batch64", inp.x[r64]))
        return [(name, {"features": x.astype(np.float32)}) for name, x in cases]
    r = pick(1)[0]
    n = int(inp.frames[r])
    for t in sorted({1, 5, max(1, n // 2), n}):
        x = inp.x[r:r + 1, :t]
        cases.append((f"batch1_time{t}_unpadded", {"features": x, "mask": np.ones((1, t), np.float32)}))
    r3 = pick(3)
    cases.append(("batch3_padded132", {"features": inp.x[r3], "mask": inp.mask[r3]}))
    r64 = pick(64)
    t = int(inp.frames[r64].max())
    cases.append((f"batch64_padded{t}", {"features": inp.x[r64, :t], "mask": inp.mask[r64, :t]}))
    return [(name, {k: np.ascontiguousarray(v, dtype=np.float32) for k, v in d.items()}) for name, d in cases]


def _floats(a: np.ndarray) -> str:
    # 9 significant digits round-trip every float32 exactly
    return "[" + ",".join(f"{float(v):.9g}" for v in np.asarray(a, np.float32).ravel()) + "]"


def parity_json(file: str, cases: list, calibration: list | None = None) -> bytes:
    """The parity vectors as JSON: per case its named inputs and PyTorch's probabilities, flat, row-major;
    then the calibration cases (k, p_raw, p_calibrated) for the service's check of its arithmetic."""
    parts = []
    for c in cases:
        ins = ",".join(f'"{k}":{{"shape":{json.dumps(list(v.shape))},"data":{_floats(v)}}}'
                       for k, v in c["inputs"].items())
        out = c["probabilities"]
        parts.append(f'{{"name":{json.dumps(c["name"])},"inputs":{{{ins}}},'
                     f'"probabilities":{{"shape":{json.dumps(list(out.shape))},"data":{_floats(out)}}}}}')
    head = {"format": 1, "model": file, "tolerance": PARITY_TOLERANCE,
            "note": "inputs are raw features (docs/models.md); probabilities are PyTorch's, float32"}
    text = json.dumps(head)[:-1] + ',"cases":[\n' + ",\n".join(parts) + "\n]"
    if calibration:
        text += ',"calibration":[\n' + ",\n".join(json.dumps(c) for c in calibration) + "\n]"
    return (text + "}\n").encode()


def run_parity(model, onnx_bytes: bytes, cases: list) -> tuple:
    """PyTorch and ONNX Runtime on each case; raises when they differ by more than the tolerance."""
    sess = ort_session(onnx_bytes)
    wrapped = Probabilities(model).eval()
    out_cases, worst = [], 0.0
    for name, inputs in cases:
        with torch.no_grad():
            ref = wrapped(*[torch.from_numpy(v) for v in inputs.values()]).numpy()
        got = sess.run(["probabilities"], with_zero_state(sess, inputs))[0]
        if got.shape != ref.shape:
            raise TrainError(f"parity case {name}: ONNX Runtime gave shape {got.shape}, PyTorch {ref.shape}")
        diff = float(np.max(np.abs(got - ref)))
        worst = max(worst, diff)
        if diff > PARITY_TOLERANCE:
            raise TrainError(f"parity case {name}: ONNX Runtime and PyTorch differ by {diff:.3g} "
                             f"(> {PARITY_TOLERANCE})")
        out_cases.append({"name": name, "inputs": inputs, "probabilities": ref.astype(np.float32)})
    return out_cases, worst
