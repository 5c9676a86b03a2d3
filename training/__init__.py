"""Model-based RL for SafeNav: what produces the learnt model f̂θ, its error bound d and the policy π.

Modules (one concept each; the public names below are imported on first use, PEP 562, so that
``safe-nav --help`` loads neither torch nor SB3):

- ``envs``: ``env_spec`` (geometry, spaces, time limit, configuration and its
  hash, action facts, all read from the env), ``load_run_env`` / ``record_run_env`` (a run folder's
  ``env_config.json``), ``wrap_deltas``;
- ``data``: ``collect_random``, ``collect_policy``, ``TransitionData`` (``data.npz``);
- ``model``: ``DynamicsMLP``, ``LearnedModel`` (``model.pt``), ``train_model``, ``ModelConfig``;
- ``error_bound``: ``three_sigma``, ``conformal``, ``local``, ``ErrorBound`` (``error_bound.json``);
- ``calibration``: closed-loop calibration of the bound on a policy's own transitions;
- ``trajectory_bound``: ``TrajectoryBound``, ``load_trajectory_bound`` (how much closer to C real
  closed-loop episodes come than the learnt model's own path: a conformal quantile over whole episodes);
- ``model_env``: ``LearnedModelEnv`` (Gymnasium) and ``LearnedModelVecEnv`` (SB3, batched);
- ``policy``: ``SB3StatePolicy``, ``load_policy`` (an SB3 zip or an ONNX graph -> ``StatePolicy``,
  unpickling nothing), ``ActionRescale`` (a policy trained under ``RescaleAction``);
- ``vecnormalize``: ``load_vecnormalize`` (SB3 ``VecNormalize`` statistics, ``ObsNormalization``, read
  with a restricted unpickler or from an ``.npz``);
- ``onnx_policy``: ``OnnxStatePolicy`` (onnxruntime, standard operators only, a torch twin of the graph);
- ``agent``: ``train_policy`` (SAC, ``policy_ep{N}.zip`` checkpoints), ``evaluate_real``, ``evaluate_model``;
- ``sac``: the default SAC trainer (SB3's losses in plain torch on batched learnt-model envs, SB3 zips);
- ``shaping``: the geodesic progress SAC learns from (``geodesic_potential``);
- ``mbrl``: ``run_mbrl`` (Algorithm 1 of the paper);
- ``analytic``: ``NominalModel``, a kinematic ``DynamicsModel`` for tests and baselines (unicycle for
  SafeDubinsNav-v0).

The protocols the verifier relies on (``StatePolicy``, ``DynamicsModel``) and the atomic writes live in
``safe_nav_core``; the CLI commands in the application package ``safe_nav``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from safe_nav_core.lazy import lazy_exports

# public name -> the module that defines it
_EXPORTS = {
    "env_spec": "training.envs",
    "load_run_env": "training.envs",
    "TransitionData": "training.data",
    "collect_random": "training.data",
    "collect_policy": "training.data",
    "LearnedModel": "training.model",
    "ModelConfig": "training.model",
    "train_model": "training.model",
    "ErrorBound": "training.error_bound",
    "load_bound": "training.error_bound",
    "TrajectoryBound": "training.trajectory_bound",
    "load_trajectory_bound": "training.trajectory_bound",
    "CalibrationConfig": "training.calibration",
    "calibrate_policy": "training.calibration",
    "LearnedModelEnv": "training.model_env",
    "LearnedModelVecEnv": "training.model_env",
    "SB3StatePolicy": "training.policy",
    "PolicyLoadRefused": "training.policy",
    "load_policy": "training.policy",
    "ActionRescale": "training.policy",
    "ObsNormalization": "training.vecnormalize",
    "load_vecnormalize": "training.vecnormalize",
    "OnnxStatePolicy": "training.onnx_policy",
    "ActionRangeWarning": "training.onnx_policy",
    "PolicyConfig": "training.agent",
    "train_policy": "training.agent",
    "MBRLConfig": "training.mbrl",
    "run_mbrl": "training.mbrl",
    "NominalModel": "training.analytic",
    "GoToGoal": "training.analytic",
}
_ALIASES = {"load_bound": "load", "load_trajectory_bound": "load"}  # exported name -> its module's name

__all__ = [
    "ActionRangeWarning",
    "ActionRescale",
    "CalibrationConfig",
    "ErrorBound",
    "GoToGoal",
    "LearnedModel",
    "LearnedModelEnv",
    "LearnedModelVecEnv",
    "MBRLConfig",
    "ModelConfig",
    "NominalModel",
    "ObsNormalization",
    "OnnxStatePolicy",
    "PolicyConfig",
    "PolicyLoadRefused",
    "SB3StatePolicy",
    "TrajectoryBound",
    "TransitionData",
    "calibrate_policy",
    "collect_policy",
    "collect_random",
    "env_spec",
    "load_bound",
    "load_policy",
    "load_run_env",
    "load_trajectory_bound",
    "load_vecnormalize",
    "run_mbrl",
    "train_model",
    "train_policy",
]

if TYPE_CHECKING:  # for type checkers and IDEs: the eager imports
    from training.agent import PolicyConfig, train_policy
    from training.analytic import GoToGoal, NominalModel
    from training.calibration import CalibrationConfig, calibrate_policy
    from training.data import TransitionData, collect_policy, collect_random
    from training.envs import env_spec, load_run_env
    from training.error_bound import ErrorBound
    from training.error_bound import load as load_bound
    from training.mbrl import MBRLConfig, run_mbrl
    from training.model import LearnedModel, ModelConfig, train_model
    from training.model_env import LearnedModelEnv, LearnedModelVecEnv
    from training.onnx_policy import ActionRangeWarning, OnnxStatePolicy
    from training.policy import ActionRescale, PolicyLoadRefused, SB3StatePolicy, load_policy
    from training.trajectory_bound import TrajectoryBound
    from training.trajectory_bound import load as load_trajectory_bound
    from training.vecnormalize import ObsNormalization, load_vecnormalize


__getattr__, __dir__ = lazy_exports("training", _EXPORTS, globals(), aliases=_ALIASES)
