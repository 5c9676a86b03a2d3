"""Model-based RL for SafeNav: what produces the learnt model f̂θ, its error bound d and the policy π.

Modules (imported on demand; nothing is imported here, so ``safe-nav --help`` stays fast):

- ``interfaces``: the ``StatePolicy`` and ``DynamicsModel`` protocols the verifier relies on;
- ``envs``: ``make_env(env_id, config)``, ``env_spec`` (geometry, spaces, time limit, configuration and its
  hash, action facts, all read from the env), ``load_run_env`` / ``record_run_env`` (a run folder's
  ``env_config.json``), ``wrap_deltas``;
- ``data``: ``collect_random``, ``collect_policy``, ``TransitionData`` (``data.npz``);
- ``model``: ``DynamicsMLP``, ``LearnedModel`` (``model.pt``), ``train_model``, ``ModelConfig``;
- ``error_bound``: ``three_sigma``, ``conformal``, ``ErrorBound`` (``error_bound.json``);
- ``model_env``: ``LearnedModelEnv`` (Gymnasium) and ``LearnedModelVecEnv`` (SB3, batched);
- ``policy``: ``SB3StatePolicy``, ``load_policy`` (any SB3 zip -> ``StatePolicy``);
- ``agent``: ``train_policy`` (SAC, ``policy_ep{N}.zip`` checkpoints), ``evaluate_real``, ``evaluate_model``;
- ``mbrl``: ``run_mbrl`` (Algorithm 1 of the paper);
- ``commands``: the ``collect``, ``train-model``, ``train-policy`` and ``mbrl`` CLI commands;
- ``analytic``: ``NominalModel``, a kinematic ``DynamicsModel`` for tests and baselines (unicycle for
  SafeDubinsNav-v0);
- ``io``: atomic file writes.
"""
