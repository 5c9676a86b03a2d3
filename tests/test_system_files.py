"""verifier.system: the problem file (errors name the key and line, refused before work), ONNX graphs in the
exporters' styles against onnxruntime, the examples' known answers, and ``safe-nav verify-system``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from verifier.system.controllers import UnsupportedOnnx, read_onnx_network
from verifier.system.problem_file import ProblemFileError, load_problem
from verifier.system.replay import replay
from verifier.system.verify_system import SystemOptions, verify_system

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples" / "system"
PENDULUM = (EXAMPLES / "pendulum" / "window_met.yaml").read_text()


def _write(tmp_path: Path, text: str) -> Path:
    (tmp_path / "controller.onnx").write_bytes((EXAMPLES / "pendulum" / "controller.onnx").read_bytes())
    path = tmp_path / "problem.yaml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("old, new, key", [
    ("type: in_box_on_window", "type: eventually", "spec.type"),
    ("initial: {theta: [1.0, 1.175], omega: [0.0, 0.2]}", "initial: {theta: [1.0, 1.175]}", "initial"),
    ("initial: {theta: [1.0, 1.175]", "initial: {theta: [1.0, 1.5]", "initial.theta"),
    ("2*sin(theta)", "2*__import__('os').getpid()", "dynamics.omega"),
    ("2*sin(theta)", "2*sinh(theta) + eval(1)", "dynamics.omega"),
    ("period: 0.05", "perod: 0.05", "perod"),
    ("steps: 20", "steps: 2.5", "steps"),
    ("window: [0.5, 1.0]", "window: [0.5, 3.0]", "spec.window"),
    ("file: controller.onnx", "file: missing.onnx", "controller.file"),
])
def test_a_malformed_file_is_refused_naming_the_key_and_line(tmp_path, old, new, key) -> None:
    assert old in PENDULUM
    text = PENDULUM.replace(old, new)
    line = 1 + next(i for i, row in enumerate(text.splitlines()) if new in row)
    path = _write(tmp_path, text)
    with pytest.raises(ProblemFileError) as err:
        load_problem(path)
    assert f"{key}:" in str(err.value), str(err.value)
    assert f"line {line}:" in str(err.value), str(err.value)


def test_yaml_tags_that_build_objects_are_refused(tmp_path) -> None:
    path = _write(tmp_path, PENDULUM.replace("name: pendulum-window-met",
                                             "name: !!python/object/apply:os.getpid []"))
    with pytest.raises(ProblemFileError, match="not valid YAML"):
        load_problem(path)


def test_the_issue_s_form_loads_with_every_key(tmp_path) -> None:
    text = PENDULUM.replace("controller:\n  file: controller.onnx",
                            "periodic: []\ndisturbance: {omega: [-0.01, 0.01]}\ncontroller:\n"
                            "  file: controller.onnx\n  input:  {offset: [0.0, 0.0], "
                            "scale: [1.0, 1.0]}\n  output: {scale: 1.0, offset: 0.0}")
    prob = load_problem(_write(tmp_path, text))
    assert prob.plant.disturbed and prob.spec.window == (0.5, 1.0) and prob.horizon == pytest.approx(1.0)


# ------------------------------------------------------------------------------------------------ ONNX
def _onnx_models():
    from onnx import TensorProto, helper, numpy_helper

    rng = np.random.default_rng(0)

    def t(name, shape):
        return numpy_helper.from_array(rng.normal(size=shape).astype(np.float32), name)

    def vi(name, shape):
        return helper.make_tensor_value_info(name, TensorProto.FLOAT, shape)

    models = {}
    # MATLAB: input (1, 1, 3), batch fixed to 1, weights among the inputs, Sub normalisation, Reshape,
    # Gemm, Sigmoid, MatMul + Add
    inits = [t("mu", (1, 1, 3)), t("W1", (8, 3)), t("b1", (8,)), t("W2", (8, 2)), t("b2", (2,)),
             numpy_helper.from_array(np.array([1, 3], np.int64), "shp")]
    nodes = [helper.make_node("Sub", ["in", "mu"], ["c"]), helper.make_node("Reshape", ["c", "shp"], ["f"]),
             helper.make_node("Gemm", ["f", "W1", "b1"], ["h"], transB=1),
             helper.make_node("Sigmoid", ["h"], ["a"]),
             helper.make_node("MatMul", ["a", "W2"], ["m"]), helper.make_node("Add", ["m", "b2"], ["out"])]
    inputs = [vi("in", [1, 1, 3])] + [helper.make_tensor_value_info(i.name, i.data_type, list(i.dims))
                                      for i in inits]
    models["matlab"] = (helper.make_graph(nodes, "m", inputs, [vi("out", [1, 2])], inits), (1, 3))
    # Keras / tf2onnx: free batch, MatMul + Add, Relu, Tanh
    inits = [t("W1", (3, 16)), t("b1", (16,)), t("W2", (16, 1)), t("b2", (1,))]
    nodes = [helper.make_node("MatMul", ["x", "W1"], ["m1"]), helper.make_node("Add", ["m1", "b1"], ["h"]),
             helper.make_node("Relu", ["h"], ["a"]), helper.make_node("MatMul", ["a", "W2"], ["m2"]),
             helper.make_node("Add", ["m2", "b2"], ["z"]), helper.make_node("Tanh", ["z"], ["y"])]
    graph = helper.make_graph(nodes, "k", [vi("x", ["unk__0", 3])], [vi("y", ["unk__0", 1])], inits)
    models["keras"] = (graph, (3,))
    # 1x1 Conv used as a dense layer on (N, 3, 1, 1), Flatten
    inits = [t("W1", (6, 3, 1, 1)), t("b1", (6,)), t("W2", (2, 6, 1, 1)), t("b2", (2,))]
    nodes = [helper.make_node("Conv", ["x", "W1", "b1"], ["h"], kernel_shape=[1, 1]),
             helper.make_node("Relu", ["h"], ["a"]), helper.make_node("Conv", ["a", "W2", "b2"], ["o"]),
             helper.make_node("Flatten", ["o"], ["y"], axis=1)]
    models["conv"] = (helper.make_graph(nodes, "c", [vi("x", ["N", 3, 1, 1])], [vi("y", ["N", 2])], inits),
                      (3, 1, 1))
    return models


@pytest.mark.parametrize("style", ["matlab", "keras", "conv"])
def test_onnx_graphs_of_the_exporters_match_onnxruntime(tmp_path, style) -> None:
    import onnx
    import onnxruntime as ort
    from onnx import helper

    graph, shape = _onnx_models()[style]
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    path = tmp_path / f"{style}.onnx"
    onnx.save(model, str(path))
    net = read_onnx_network(path)
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    x = np.random.default_rng(1).normal(size=(50, net.n_in))
    ref = np.concatenate([sess.run(None, {sess.get_inputs()[0].name: xi.reshape(1, *shape).astype(np.float32)}
                                   )[0].reshape(1, -1) for xi in x])
    assert net(x).shape == ref.shape
    np.testing.assert_allclose(net(x), ref, atol=1e-6)


def test_onnx_with_an_unsupported_or_custom_operator_is_refused(tmp_path) -> None:
    import onnx
    from onnx import TensorProto, helper

    for op, domain in (("Softmax", ""), ("MyOp", "com.example")):
        node = helper.make_node(op, ["x"], ["y"], domain=domain)
        x = helper.make_tensor_value_info("x", TensorProto.FLOAT, ["N", 2])
        y = helper.make_tensor_value_info("y", TensorProto.FLOAT, ["N", 2])
        graph = helper.make_graph([node], "g", [x], [y])
        model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13),
                                                        helper.make_opsetid("com.example", 1)])
        path = tmp_path / f"{op}.onnx"
        onnx.save(model, str(path))
        with pytest.raises(UnsupportedOnnx, match=op):
            read_onnx_network(path)


# -------------------------------------------------------------------------------------------- examples
KNOWN = [  # file, grid, verdict, (safe fraction lo, hi)
    ("pendulum/window_met.yaml", 101, "safe", (1.0, 1.0)),
    ("pendulum/window_missed.yaml", 101, "unsafe", (0.2, 0.55)),
    ("double_integrator/goal_met.yaml", 101, "safe", (1.0, 1.0)),
    ("double_integrator/goal_missed.yaml", 101, "unsafe", (0.87, 0.8934)),
    ("unicycle/reach_avoid.yaml", 51, "safe", (1.0, 1.0)),
    ("unicycle/reach_avoid_missed.yaml", 51, "unsafe", (0.0, 0.95)),
    ("car4d/goal_missed.yaml", 15, "unsafe", (0.0, 0.0)),
]


@pytest.mark.parametrize("file, grid, verdict, fraction", KNOWN)
def test_the_examples_give_their_known_answers(file, grid, verdict, fraction) -> None:
    prob = load_problem(EXAMPLES / file)
    rep = verify_system(prob, SystemOptions(grid=grid, n_random=64))
    assert rep.verdict == verdict, rep.reasons
    assert fraction[0] - 1e-9 <= rep.safe_fraction <= fraction[1] + 1e-9
    if verdict == "unsafe":  # an independent replay (its own solve_ivp call) violates as well
        again = replay(prob.plant, prob.controller, prob.spec.components(prob.horizon),
                       np.asarray(rep.counterexample["x0"]), prob.period, prob.steps)
        assert again.violated and again.rho == pytest.approx(rep.counterexample["rho"], abs=1e-6)


@pytest.mark.expensive
def test_the_pendulum_s_safe_part_is_sound_against_simulation() -> None:
    """Every start the grid certifies (lower bound > 0) is safe in a dense simulation of the loop."""
    from verifier.system.verify_system import lower_bound

    prob = load_problem(EXAMPLES / "pendulum" / "window_missed.yaml")
    rep = verify_system(prob, SystemOptions(grid=101, n_random=32))
    u = (np.arange(12) + 0.5) / 12
    x0 = np.stack(np.meshgrid(1.0 + 0.175 * u, 0.2 * u, indexing="ij"), -1).reshape(-1, 2)
    value, band, _ = lower_bound(rep.result, x0)
    comps = prob.spec.components(prob.horizon)
    for x in x0[value - band > 0]:
        assert not replay(prob.plant, prob.controller, comps, x, prob.period, prob.steps).violated


def test_an_oversized_grid_is_refused_before_work_naming_one_that_fits() -> None:
    from verifier.system.verify_system import SystemTooLarge

    prob = load_problem(EXAMPLES / "car4d" / "stay_in_lane.yaml")
    with pytest.raises(SystemTooLarge, match=r"--grid \d+"):
        verify_system(prob, SystemOptions(grid=201, max_seconds=60))


def test_the_cli_prints_one_json_object_and_the_result_line(tmp_path, capsys) -> None:
    from safe_nav.cli import main

    code = main(["verify-system", str(EXAMPLES / "double_integrator" / "goal_missed.yaml"), "--grid", "61",
                 "--json", "--fail-on", "unsafe", "--figure", str(tmp_path / "f.png")])
    out, err = capsys.readouterr()
    data = json.loads(out)
    assert code == 3 and data["verdict"] == "unsafe" and data["result"] == "falsified"
    assert set(data["counterexample"]) >= {"x0", "t", "x"} and 0 < data["safe_fraction"] < 1
    assert err.strip().splitlines()[-1].startswith("double-integrator-goal-missed,falsified,")
    assert (tmp_path / "f.png").stat().st_size > 1000
    code = main(["verify-system", str(EXAMPLES / "double_integrator" / "goal_met.yaml"), "--grid", "61",
                 "--no-figure"])
    out, _ = capsys.readouterr()
    assert code == 0 and "SAFE" in out
    assert out.strip().splitlines()[-1].startswith("double-integrator-goal-met,verified,")
