"""The names of the reproduce pipeline's controllers and of the folders their results go to, in one place
(the stages write them, the figures, tables and sweeps read them):

    <out>/<env folder>/model_<n>/                    a model's run folder (data, model, policies, bounds)
    <out>/<env folder>/model_<n>/verify_<c><tag><v>  controller c's verification and ground truth
                                                     (v: a bound variant's suffix, none for the main one)

A controller is ``ep<K>`` (the SAC checkpoint after K episodes) or ``goal`` (the go-to-goal baseline).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from safe_nav.reproduction.plan import EnvPlan, Variant

__all__ = [
    "closed_loop_bound_name", "controller_bound_file", "controller_file", "controller_folder",
    "controller_folder_name", "controller_inputs", "controller_label", "controller_policy", "model_folder",
    "variant_suffix",
]


def model_folder(env_dir: Path, n: int) -> Path:
    """The run folder of the model trained on ``n`` samples."""
    return Path(env_dir) / f"model_{n}"


def variant_suffix(variant: Variant | None) -> str:
    """The folder suffix of a bound variant (none for the main verification)."""
    return "" if variant is None else variant.suffix


def controller_folder_name(plan: EnvPlan, n: int, controller: str, variant: Variant | None = None) -> str:
    """``<env folder>/model_<n>/verify_<controller><tag><variant suffix>``, relative to the output folder."""
    return f"{plan.folder_name}/model_{n}/verify_{controller}{plan.tag}{variant_suffix(variant)}"


def controller_folder(out: Path, plan: EnvPlan, n: int, controller: str, variant: Variant | None = None
                      ) -> Path:
    """Where the verification and ground truth of one controller of the plan go (``variant`` None: the
    main verification, with the plan's bound)."""
    return Path(out) / controller_folder_name(plan, n, controller, variant)


def controller_label(controller: str) -> str:
    """The controller as the figures and tables name it."""
    return "go-to-goal" if controller == "goal" else f"SAC {controller}"


def controller_file(controller: str) -> str | None:
    """The policy file of a controller in its model folder (None for a baseline: it is code)."""
    from training.agent import checkpoint_name

    return checkpoint_name(int(controller[2:])) if controller.startswith("ep") else None


def controller_policy(run: Any, controller: str) -> Any:
    """The controller as a ``StatePolicy``: a checkpoint of the run, or a baseline built for its env."""
    name = controller_file(controller)
    if name is not None:
        return run.policy(name)
    if controller == "goal":
        from training.analytic import GoToGoal

        return GoToGoal(run.geometry)
    raise ValueError(f"unknown controller {controller!r}")


def controller_bound(run: Any, controller: str, kind: str, file: Path, policy: Any) -> Any:
    """The bound ``kind`` of ``file`` for the controller (``policy``, loaded), checked to be its bound: a
    closed-loop file must record the checkpoint's SHA-256, or a code controller's behavioural
    fingerprint (``Run.bound``)."""
    return run.bound(kind, controller_file(controller), file=file, controller=policy)


def closed_loop_bound_name(controller: str) -> str:
    """``error_bound_<policy stem>.json``: the file ``safe-nav calibrate`` writes for that policy."""
    from training.error_bound import policy_bound_name

    return policy_bound_name(controller_file(controller) or controller)


def controller_bound_file(model_dir: Path, controller: str, variant: Variant | None) -> Path:
    """The bound file a controller's verification reads: the validation split's, or its closed-loop one."""
    if variant is None or variant.calibration == "validation":
        return model_dir / "error_bound.json"
    return model_dir / closed_loop_bound_name(controller)


def controller_inputs(model_dir: Path, controller: str, bound_file: Path) -> list[Path]:
    """The files a controller's verification reads: the env record, the model, the bound, the policy."""
    name = controller_file(controller)
    return [model_dir / "env_config.json", model_dir / "model.pt", bound_file] + (
        [model_dir / name] if name else [])
