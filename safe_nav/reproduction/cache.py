"""The stage cache: a stage is skipped iff its key and its outputs are unchanged.

Every stage writes its outputs into its folder plus a stamp ``.<stage>.stamp.json`` beside them with the
stage's config, the sha256 of each input file (the upstream stages' outputs) and of each output file, and
the seconds it took. The key is a hash of

- the stage's config (the settings of the plan it uses),
- the hashes of its input files, and
- the version of the code it runs (:func:`code_version`): a hash of the sources of every package the
  stage executes, of the function that builds it, and the versions of the libraries its numbers depend on.

So changing a setting, an upstream output or a source file redoes exactly the stages downstream of it;
an edit to ``verifier/`` reruns verification and ground truth, an edit to ``training/`` the training
stages and everything after them. A stage never reads the key of another stage, so executors (local or
Ray) can run independent stages in any order and on any machine that sees the folder.

A stage never writes its folder in place: it writes into a fresh sibling folder, its outputs are checked
there and its stamp is written there last, and only then is the result put in place
(:mod:`safe_nav_core.io`), the way its folder is shared (:data:`FolderMode`). A stage that fails or is
interrupted leaves its folder as it was (or no folder), never a half-written one or a mix of two runs,
and a stamp always describes the outputs beside it.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import importlib.metadata
import importlib.util
import inspect
import json
import os
import shutil
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from safe_nav_core.io import atomic_write_text, file_sha256, folder_swap, move_in, new_dir

STAMP_VERSION = 3

# The libraries whose versions are part of every key: their numbers are the stages' numbers.
LIBRARIES = ("numpy", "torch", "stable_baselines3", "gymnasium", "pymunk", "numba", "scipy")

TRAINING_PACKAGES = ("safe_nav_core", "safe_nav_envs", "training")
VERIFIER_PACKAGES = (*TRAINING_PACKAGES, "verifier")

FolderMode = Literal["own", "shared", "run", "direct"]
"""How a stage puts what it wrote in place; each way leaves the folder as it was when the stage fails.

- ``"own"``: the folder is the stage's alone (a safe set, the figures, a sweep point): written whole from
  empty in a fresh sibling, swapped in (files of an older plan do not survive).
- ``"shared"``: stages fill the folder one after the other, never side by side (a controller's
  verification, then its ground truth): the fresh sibling starts with the other stages' files (hard
  links) and is swapped in whole.
- ``"run"``: a run folder that other stages fill at the same time, beside its report folders: the
  outputs are written in a fresh sibling and moved in once complete, the stamp last
  (:func:`safe_nav_core.io.move_in`).
- ``"direct"``: a stage whose one output is a single file, written atomically straight into the folder
  (a closed-loop bound file, which names the model by its path relative to the file).
"""


def _json_default(obj: Any) -> Any:
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, tuple):
        return list(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def plain(obj: Any) -> Any:
    """``obj`` with numpy scalars and arrays turned into plain Python values."""
    return None if obj is None else json.loads(json.dumps(obj, default=_json_default))


def canonical(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, default=_json_default)


def write_json(path: Path, obj: Any) -> Path:
    return atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True, default=_json_default) + "\n")


def package_root(package: str) -> Path:
    """The folder of an importable package, found without importing it."""
    spec = importlib.util.find_spec(package)
    if spec is None or not spec.submodule_search_locations:
        raise ModuleNotFoundError(f"package {package!r} not found")
    return Path(next(iter(spec.submodule_search_locations))).resolve()


@functools.cache
def source_hash(package: str) -> str:
    """SHA-256 over the relative paths and bytes of every ``.py`` file of ``package`` (an editable or a
    regular install alike: the files that run are the files hashed)."""
    root = package_root(package)
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        h.update(path.relative_to(root).as_posix().encode() + b"\0")
        h.update(path.read_bytes())
        h.update(b"\0")
    return h.hexdigest()


@functools.cache
def library_versions() -> dict[str, str]:
    versions = {}
    for name in LIBRARIES:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = "absent"
    return versions


@functools.cache
def function_hash(function: Callable[..., Any]) -> str:
    """SHA-256 of a function's source, read once per process (one consistent version per run)."""
    return hashlib.sha256(inspect.getsource(function).encode()).hexdigest()[:16]


def code_version(packages: Sequence[str], *functions: Callable[..., Any]) -> dict[str, Any]:
    """The version of the code a stage runs: the source hash of each package, of each function (the
    stage's builder, with the ``run`` it defines) and the library versions. Part of the stage's key."""
    return {
        "packages": {p: source_hash(p)[:16] for p in packages},
        "functions": {f.__qualname__: function_hash(f) for f in functions},
        "libraries": library_versions(),
    }


@dataclass
class Stage:
    """One cached step: ``run(out)`` writes ``outputs`` (paths relative to ``out``) from ``inputs``.

    ``out`` is the folder to write into: a fresh sibling of ``folder`` that replaces it (or whose files
    are moved into it) once the outputs are all there, or ``folder`` itself for ``mode`` "direct"
    (:data:`FolderMode`). Inputs are read from where they are (``inputs``, ``folder``).

    ``cpus``: the cores the stage keeps busy (a resource hint for executors that schedule stages side by
    side: a verification asks for its solver threads, training for one CPU).
    """

    name: str  # unique in the plan, e.g. "SafeLandNav-v0/model_300/policy"
    folder: Path
    config: dict[str, Any]
    inputs: list[Path]
    outputs: list[str]
    run: Callable[[Path], dict[str, Any] | None]
    cpus: int = 1
    mode: FolderMode = "run"  # the default never removes a file that another stage wrote
    after: list[str] = field(default_factory=list)  # stages that must finish first (set by the plan)

    @property
    def stamp_path(self) -> Path:
        return self.folder / f".{self.name.rsplit('/', 1)[-1]}.stamp.json"

    @property
    def output_paths(self) -> list[Path]:
        return [self.folder / rel for rel in self.outputs]

    def key(self) -> tuple[str, dict[str, str]]:
        """The cache key and the input hashes, each input named relative to the stage's folder: the same
        stage has the same key however its output folder is spelled (``results``, ``./results``, an
        absolute path) and wherever the folder is moved."""
        inputs = {os.path.relpath(p, self.folder): file_sha256(p) for p in self.inputs}
        digest = hashlib.sha256(canonical({"config": self.config, "inputs": inputs}).encode()).hexdigest()
        return digest, inputs

    def cached_stamp(self) -> dict[str, Any] | None:
        """The stamp if the outputs are up to date with the current config, code and inputs, else None."""
        try:
            stamp = json.loads(self.stamp_path.read_text())
        except (OSError, json.JSONDecodeError):
            return None
        if not all(p.is_file() for p in self.inputs):
            return None
        if stamp.get("version") != STAMP_VERSION or stamp.get("key") != self.key()[0]:
            return None
        if set(stamp.get("outputs", {})) != set(self.outputs):
            return None
        for rel, digest in stamp.get("outputs", {}).items():
            p = self.folder / rel
            if not p.is_file() or file_sha256(p) != digest:
                return None
        return stamp

    @contextlib.contextmanager
    def writing(self) -> Iterator[Path]:
        """The folder ``run`` writes into: a fresh one, put in place when the block ends without an
        exception and removed otherwise (``folder`` then is as it was), or for "direct" ``folder`` itself
        (its one output written atomically); see :data:`FolderMode`."""
        if self.mode == "direct":
            self.folder.mkdir(parents=True, exist_ok=True)
            yield self.folder
        elif self.mode == "run":
            short = self.name.rsplit("/", 1)[-1]
            scratch = new_dir(self.folder.parent, prefix=f".{self.folder.name}.{short}.")
            try:
                yield scratch
                move_in(scratch, self.folder, last=[self.stamp_path.name])
            finally:
                shutil.rmtree(scratch, ignore_errors=True)
        elif self.mode in ("own", "shared"):
            carry: list[str] = []
            if self.mode == "shared" and self.folder.is_dir():
                mine = {self.stamp_path.name} | {Path(rel).parts[0] for rel in self.outputs}
                carry = sorted(p.name for p in self.folder.iterdir() if p.name not in mine)
            with folder_swap(self.folder, carry) as tmp:
                yield tmp
        else:
            raise ValueError(f"stage {self.name}: unknown folder mode {self.mode!r}")

    def execute(self) -> tuple[dict[str, Any], bool]:
        """Run unless cached; returns (stamp, cached). The outputs are written whole and checked, and the
        stamp beside them last, before anything is put in place (:meth:`writing`)."""
        stamp = self.cached_stamp()
        if stamp is not None:
            return stamp, True
        missing = [str(p) for p in self.inputs if not p.is_file()]
        if missing:
            raise RuntimeError(f"stage {self.name}: inputs missing {missing} (their stage did not run)")
        with self.writing() as out:
            t0 = time.perf_counter()
            info = self.run(out) or {}
            seconds = time.perf_counter() - t0
            key, inputs = self.key()
            missing = [rel for rel in self.outputs if not (out / rel).is_file()]
            if missing:
                raise RuntimeError(f"stage {self.name} did not write {missing}")
            stamp = {
                "version": STAMP_VERSION,
                "stage": self.name,
                "key": key,
                "config": self.config,
                "inputs": inputs,
                "outputs": {rel: file_sha256(out / rel) for rel in self.outputs},
                "seconds": seconds,
                "info": plain(info),
                "finished": time.strftime("%Y-%m-%dT%H:%M:%S"),
            }
            write_json(out / self.stamp_path.name, stamp)
        return stamp, False


@dataclass
class StageRecord:
    """What one run of the plan did with one stage."""

    name: str
    cached: bool
    seconds: float  # wall time of this run (about 0 when cached)
    compute_seconds: float  # what the stage took when it was computed (from its stamp)


def link_stages(stages: Sequence[Stage]) -> list[Stage]:
    """Set each stage's ``after`` to the stages that write its inputs; checks the names are unique and
    that every producer comes before its consumers (so running the list in order is always valid)."""
    producer: dict[Path, str] = {}
    seen: set[str] = set()
    for stage in stages:
        if stage.name in seen:
            raise ValueError(f"two stages named {stage.name!r}")
        stage.after = sorted({producer[p] for p in stage.inputs if p in producer})
        seen.add(stage.name)
        for p in stage.output_paths:
            producer[p] = stage.name
    return list(stages)
