"""Learned policies: shared encoder, ACT (A0), ACT + phase (A1), flat (T_U), routed TRACT, phase heads.

Entry points: ``config.PolicyConfig``, ``model.build_model``, ``losses.StageSpec``,
``checkpoint.save_checkpoint`` / ``load_checkpoint`` and ``runtime_policy.TractPolicy`` (the
runtime Policy protocol of ``base``). See docs/policy.md.
"""
