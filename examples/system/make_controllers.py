"""Write the example controllers as ONNX graphs with ``onnx.helper`` (deterministic: run it again and the
files are the same). Each uses another exporter's style, so the examples exercise the loader:

- pendulum/controller.onnx: an MLP 2-16-1 (tanh) trained with torch to imitate
  u*(theta, omega) = -(2 sin(theta) + 4 theta + 4 omega) / 8 (the closed loop theta'' = -4 theta - 4 omega,
  critically damped), with an input normalisation node (Sub, Div) and Gemm layers (torch / MATLAB style);
- double_integrator/controller.onnx: the linear u = -k1 x - k2 v as MatMul + Add (Keras / tf2onnx style);
- unicycle/controller.onnx: [v, omega] = [1, 2 tanh(-2 (y - 1) - 2.5 theta)] as 1x1 Conv layers on an input
  shaped (N, 3, 1, 1), then Flatten;
- car4d/controller.onnx: [omega, a] = [2 tanh(-2 y - 2.5 theta), 1.5 tanh(1 - v)] in MATLAB's old
  exportONNXNetwork style: batch fixed to 1, input (1, 1, 4), the weights listed among the graph's inputs,
  a Reshape to (1, 4), MatMul + Add.

    python examples/system/make_controllers.py
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

HERE = Path(__file__).resolve().parent
K_DOUBLE_INTEGRATOR = (1.0, 1.5)


def _tensor(name: str, a: np.ndarray) -> onnx.TensorProto:
    return numpy_helper.from_array(np.asarray(a, dtype=np.float32), name)


def _save(graph: onnx.GraphProto, path: Path) -> None:
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)], producer_name="safe-nav")
    model.ir_version = 8
    onnx.checker.check_model(model)
    path.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(model, str(path))


def pendulum_weights(seed: int = 0) -> dict[str, np.ndarray]:
    import torch

    torch.manual_seed(seed)
    torch.set_num_threads(1)
    rng = np.random.default_rng(seed)
    lo, hi = np.array([-0.5, -1.5]), np.array([1.6, 0.6])
    x = lo + rng.random((4096, 2)) * (hi - lo)
    y = -(2 * np.sin(x[:, 0]) + 4 * x[:, 0] + 4 * x[:, 1]) / 8
    mean, std = x.mean(axis=0), x.std(axis=0)
    net = torch.nn.Sequential(torch.nn.Linear(2, 16), torch.nn.Tanh(), torch.nn.Linear(16, 1))
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    xt = torch.tensor((x - mean) / std, dtype=torch.float32)
    yt = torch.tensor(y[:, None], dtype=torch.float32)
    for it in range(3000):
        if it == 2000:
            for g in opt.param_groups:
                g["lr"] = 1e-3
        opt.zero_grad()
        loss = torch.mean((net(xt) - yt) ** 2)
        loss.backward()
        opt.step()
    w = {k: v.detach().numpy().astype(np.float64) for k, v in net.state_dict().items()}
    return {"mean": mean, "std": std, "W1": w["0.weight"], "b1": w["0.bias"], "W2": w["2.weight"],
            "b2": w["2.bias"], "rmse": np.array(float(loss.detach()) ** 0.5)}


def pendulum(path: Path) -> float:
    p = pendulum_weights()
    nodes = [
        helper.make_node("Sub", ["state", "mean"], ["centred"]),
        helper.make_node("Div", ["centred", "std"], ["normalised"]),
        helper.make_node("Gemm", ["normalised", "W1", "b1"], ["h1"], transB=1),
        helper.make_node("Tanh", ["h1"], ["a1"]),
        helper.make_node("Gemm", ["a1", "W2", "b2"], ["torque"], transB=1),
    ]
    inits = [_tensor(k, p[k]) for k in ("mean", "std", "W1", "b1", "W2", "b2")]
    graph = helper.make_graph(nodes, "pendulum", [helper.make_tensor_value_info("state", TensorProto.FLOAT,
                                                                                   ["N", 2])],
                              [helper.make_tensor_value_info("torque", TensorProto.FLOAT, ["N", 1])], inits)
    _save(graph, path)
    return float(p["rmse"])


def double_integrator(path: Path) -> None:
    k1, k2 = K_DOUBLE_INTEGRATOR
    nodes = [helper.make_node("MatMul", ["x", "K"], ["Kx"]), helper.make_node("Add", ["Kx", "c"], ["u"])]
    inits = [_tensor("K", np.array([[-k1], [-k2]])), _tensor("c", np.zeros(1))]
    graph = helper.make_graph(nodes, "double_integrator",
                              [helper.make_tensor_value_info("x", TensorProto.FLOAT, ["unk__0", 2])],
                              [helper.make_tensor_value_info("u", TensorProto.FLOAT, ["unk__0", 1])], inits)
    _save(graph, path)


def unicycle(path: Path) -> None:
    nodes = [
        helper.make_node("Conv", ["s", "W1", "b1"], ["h"], kernel_shape=[1, 1]),
        helper.make_node("Tanh", ["h"], ["a"]),
        helper.make_node("Conv", ["a", "W2", "b2"], ["o"], kernel_shape=[1, 1]),
        helper.make_node("Flatten", ["o"], ["u"], axis=1),
    ]
    inits = [_tensor("W1", np.array([0.0, -2.0, -2.5]).reshape(1, 3, 1, 1)), _tensor("b1", np.array([2.0])),
             _tensor("W2", np.array([0.0, 2.0]).reshape(2, 1, 1, 1)), _tensor("b2", np.array([1.0, 0.0]))]
    graph = helper.make_graph(nodes, "unicycle", [helper.make_tensor_value_info("s", TensorProto.FLOAT,
                                                                                  ["N", 3, 1, 1])],
                              [helper.make_tensor_value_info("u", TensorProto.FLOAT, ["N", 2])], inits)
    _save(graph, path)


def car4d(path: Path) -> None:
    W1 = np.array([[0.0, 0.0], [-2.0, 0.0], [-2.5, 0.0], [0.0, -1.0]])  # (4, 2): x @ W1
    b1 = np.array([0.0, 1.0])
    W2 = np.array([[2.0, 0.0], [0.0, 1.5]])
    b2 = np.zeros(2)
    nodes = [
        helper.make_node("Reshape", ["input", "shape"], ["flat"]),
        helper.make_node("MatMul", ["flat", "W1"], ["m1"]),
        helper.make_node("Add", ["m1", "b1"], ["h"]),
        helper.make_node("Tanh", ["h"], ["a"]),
        helper.make_node("MatMul", ["a", "W2"], ["m2"]),
        helper.make_node("Add", ["m2", "b2"], ["output"]),
    ]
    arrays = {"W1": W1, "b1": b1, "W2": W2, "b2": b2}
    inits = [_tensor(k, v) for k, v in arrays.items()]
    inits.append(numpy_helper.from_array(np.array([1, 4], dtype=np.int64), "shape"))
    inputs = [helper.make_tensor_value_info("input", TensorProto.FLOAT, [1, 1, 4])]
    inputs += [helper.make_tensor_value_info(k, TensorProto.FLOAT, list(v.shape)) for k, v in arrays.items()]
    inputs.append(helper.make_tensor_value_info("shape", TensorProto.INT64, [2]))
    graph = helper.make_graph(nodes, "car4d", inputs,
                              [helper.make_tensor_value_info("output", TensorProto.FLOAT, [1, 2])], inits)
    _save(graph, path)


if __name__ == "__main__":
    rmse = pendulum(HERE / "pendulum" / "controller.onnx")
    print(f"pendulum controller: training rmse {rmse:.2e}")
    double_integrator(HERE / "double_integrator" / "controller.onnx")
    unicycle(HERE / "unicycle" / "controller.onnx")
    car4d(HERE / "car4d" / "controller.onnx")
