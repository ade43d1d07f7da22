"""``idbf-lr wrap``: one ``safety_filtered`` checkpoint from any saved LeRobot policy and an iDBF.

Data flow: checkpoint (base policy) + checkpoint (idbf) -> **one filtered checkpoint** -> ``lerobot-eval
--policy.path``, ``SafetyFilteredPolicy.from_pretrained``, the hub. The filter's action box and fallback come
from ``env`` when it is given (an ``EnvSpec``), else from the barrier (the action box it was trained in,
``IDBFConfig.action_box``, and a zero-action fallback clipped to it).
"""

from __future__ import annotations

import dataclasses
import logging
import os
import shutil
from pathlib import Path

from idbf_lr.envs.spec import get_env_spec

logger = logging.getLogger(__name__)
REFERENCE_BASE = "idbf_reference"  # --base for the paper's pi_ref of --env (a policy type with no weights)


def wrap_policy(
    base: str,
    idbf: str,
    output_dir: str | Path,
    *,
    env: str | None = None,
    b0: float | None = None,
    ood: bool = True,
    fallback: str | None = None,
    link_idbf: bool = False,
    force: bool = False,
    disturbance_gain: float = 0.0,
) -> Path:
    """Write the filtered policy ``base`` + iDBF-QP of ``idbf`` to ``output_dir`` and return the folder.

    Args:
        base: a saved LeRobot policy (folder or hub repo id) or ``"idbf_reference"`` (pi_ref of ``env``).
        idbf: an idbf checkpoint (folder or hub repo id).
        env: ``nav`` or ``driving``: its action box and fallback action (``None``: the barrier's box and a
            zero action).
        b0: the run-time margin (``None``: the idbf checkpoint's ``filter_margin``).
        ood: the out-of-distribution fallback on (default) or off (the paper's filter).
        fallback: a ``FallbackConfig`` mode for the fallback action (``None``: the env's, else ``"zero"``);
            ``"data"`` needs a barrier with a demonstration bank (``idbf-lr check --calibrate``).
        link_idbf: record the idbf folder's path relative to ``output_dir`` instead of copying it into
            ``barrier/`` (how the shipped filtered policies share the shipped idbf; ``push_to_hub`` still
            uploads a copy).
        force: wrap a barrier whose trust report (``trust_report.json`` in its folder, written by
            ``idbf-lr check --save`` and ``idbf-lr train``) failed.
        disturbance_gain: the observer of B's rate (``SafetyFilteredConfig.disturbance_gain``; 0: the
            paper's constraint).

    Raises:
        ValueError: the base policy's action dimension differs from the barrier's, ``base`` is
            ``idbf_reference`` without ``env``, or the barrier's trust report failed (without ``force``).
        FileNotFoundError: a checkpoint is missing.
    """
    from lerobot.configs.policies import PreTrainedConfig

    from idbf_lr.filters.configuration_safety_filtered import SafetyFilteredConfig
    from idbf_lr.filters.modeling_safety_filtered import SafetyFilteredPolicy
    from idbf_lr.filters.outcome import FallbackConfig, OutOfDistributionConfig
    from idbf_lr.policies.loading import LoadedPolicy, load_policy, resolve_checkpoint
    from idbf_lr.policies.reference import ReferenceConfig, ReferencePolicy

    spec = get_env_spec(env) if env is not None else None  # an unknown env fails before any loading
    if base == REFERENCE_BASE and env is None:
        raise ValueError(f"--base {REFERENCE_BASE} is the reference controller of an env: pass --env")
    idbf_folder = resolve_checkpoint(idbf)
    check_trust_report(idbf_folder, force)
    barrier = load_policy(idbf_folder, "idbf", processors=False).policy
    if base == REFERENCE_BASE:
        loaded = LoadedPolicy(ReferencePolicy(ReferenceConfig(task=env, device="cpu")), None, None)
    else:
        loaded = load_policy(resolve_checkpoint(base))
    (low, high), env_fallback = barrier.config.action_box, None
    if spec is not None:
        low, high, env_fallback = list(spec.action_low), list(spec.action_high), spec.fallback_action
    if fallback is not None:
        fallback_config = FallbackConfig(mode=fallback)
    elif env_fallback is not None:
        fallback_config = FallbackConfig(mode="constant", action=tuple(env_fallback))
    else:
        fallback_config = FallbackConfig()
    config = SafetyFilteredConfig(
        image_key=barrier.config.image_key,
        action_low=list(low),
        action_high=list(high),
        b0=b0,
        fallback=fallback_config,
        ood=OutOfDistributionConfig() if ood else OutOfDistributionConfig.off(),
        disturbance_gain=disturbance_gain,
        input_features={**(loaded.policy.config.input_features or {}), **barrier.config.input_features},
        output_features=dict(barrier.config.output_features),
    )
    policy = SafetyFilteredPolicy.from_barrier_model(
        loaded.policy, barrier, config, loaded.preprocessor, loaded.postprocessor
    )
    output = Path(output_dir)
    policy.save_pretrained(output)
    if link_idbf:
        relative = os.path.relpath(idbf_folder.resolve(), output.resolve())
        saved = PreTrainedConfig.from_pretrained(output)
        dataclasses.replace(saved, barrier_model_path=relative).save_pretrained(output)
        shutil.rmtree(output / "barrier")
    return output


def check_trust_report(idbf_folder: Path, force: bool) -> None:
    """Refuse a barrier whose saved trust report failed (unless ``force``); warn when it has none."""
    from idbf_lr.policies.checks import TRUST_REPORT_FILE, saved_trust_report

    report = saved_trust_report(idbf_folder)
    if report is None:
        logger.warning(
            "%s has no %s: run `idbf-lr check --policy %s --root <held-out data> --save` to know whether "
            "its barrier can be trusted",
            idbf_folder,
            TRUST_REPORT_FILE,
            idbf_folder,
        )
        return
    if not report["passed"] and not force:
        raise ValueError(
            f"the barrier's trust report failed ({idbf_folder / TRUST_REPORT_FILE}: {report.get('summary', 'see the file')}); "
            "pass --force to wrap it anyway"
        )
