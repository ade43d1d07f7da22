"""``SafetyFilteredPolicy``: any LeRobot policy (or callable) with a safety filter on its actions.

Data flow: the last stage of env -> dataset -> trainer -> checkpoint -> **filter** -> env. It is handed a
base policy and an ``ActionFilter`` (``IDBFQPFilter`` or a sampling baseline) built from trained
models; it never trains, and it does not reach back into datasets or training code.

It is a real ``PreTrainedPolicy`` (``select_action``, ``reset``) of type ``safety_filtered``, laid out as
LeRobot's factory expects (``configuration_/modeling_/processor_safety_filtered.py``), so
``lerobot-eval --policy.path=<saved filtered policy>`` and LeRobot's rollout code run it.

Observations and actions: the wrapper takes the observation batch *as the env gives it* (after
``lerobot.envs.utils.preprocess_observation``: the image under ``"observation.image"``, ``(B, 3, H, W)``
float in ``[0, 1]``) and returns actions in *env units*. The base policy's own processors run inside
the wrapper: ``u_ref = base_postprocessor(base.select_action(base_preprocessor(batch)))``; the wrapper's
own processors (``make_safety_filtered_pre_post_processors``) only rename nothing and place tensors::

    policy = SafetyFilteredPolicy.from_barrier_model(act_policy, idbf_model, SafetyFilteredConfig(),
        base_preprocessor=act_pre, base_postprocessor=act_post)  # the box: the checkpoint's
    pre, post = identity_processors()
    env_pre = env_post = identity_processors()[0]
    eval_policy(env, policy, env_pre, env_post, pre, post, n_episodes=20)   # or rollout(...)
    policy.last_diagnostics  # FilterDiagnostics of the latest step
    policy.episode_statistics  # steps, interventions and status counts since the last reset

Whole chunks: ``predict_action_chunk(batch)`` returns the base policy's chunk ``(B, T, m)`` filtered as a
whole, each action after the first projected at the latent the world model imagines for it
(``idbf_lr.filters.chunks``; ``last_chunk_diagnostics``), for code that asks a policy for chunks (LeRobot's
async policy server); ``select_action`` is the stronger filter where each observation reaches it.

``save_pretrained(folder)`` writes one checkpoint of the whole filtered policy: its ``config.json`` (a
``SafetyFilteredConfig`` that points at ``base_policy/`` and ``barrier/``), the wrapper's processor JSON,
the base policy with its processors under ``base_policy/`` and the barrier model under ``barrier/``, each
a checkpoint of its own; ``SafetyFilteredPolicy.from_pretrained(folder or hub id)`` puts them back
together (a part may also be a hub repo id). Both parts must be LeRobot ``PreTrainedPolicy`` objects and
the filter the iDBF-QP (the sampling baselines are not saved).

In LeRobot's robot loop (``lerobot-record --robot.type=... --policy.path=<filtered policy>``), LeRobot
loads it with the dataset it records into; ``match_robot_features`` then checks the robot against the
filter (its camera key and frame size, its number of action dimensions) with a one-line error on a
mismatch, and every step shows live in the loop's Rerun recording (``live_view``; ``config.rerun``).
"""

from __future__ import annotations

import contextlib
import contextvars
import dataclasses
import logging
import weakref
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, Protocol

import torch
from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import FeatureType
from lerobot.policies.pretrained import PreTrainedPolicy
from torch import nn

from idbf_lr.certificate.protocol import LatentBarrierModel
from idbf_lr.filters.barrier_filter import IDBFQPFilter, check_action_dim, make_idbf_filter
from idbf_lr.filters.chunks import ChunkDiagnostics, WorldModelStep, check_chunk_filter, filter_chunk
from idbf_lr.filters.configuration_safety_filtered import SafetyFilteredConfig
from idbf_lr.filters.live_view import LiveFilterView, RobotKeys
from idbf_lr.filters.outcome import FilterDiagnostics, FilterStatus, falls_back
from idbf_lr.filters.processor_safety_filtered import make_safety_filtered_pre_post_processors

Batch = dict[str, Any]
BASE_POLICY_DIR, BARRIER_DIR = "base_policy", "barrier"  # the parts of a saved filtered policy
# LeRobot policies whose predict_action_chunk stacks an observation history that only select_action fills.
HISTORY_POLICY_TYPES = ("diffusion", "vqbet")
SINGLE_CAMERA_KEY = "observation.image"  # LeRobot's OBS_IMAGE: a single-camera env's image
ROBOT_CAMERA_PREFIX = "observation.images."  # a LeRobot robot's camera <name>: observation.images.<name>
logger = logging.getLogger(__name__)
# LeRobot's feature dict of the robot a filtered policy is being loaded for (``loading_for_robot``).
_ROBOT_FEATURES: contextvars.ContextVar[dict | None] = contextvars.ContextVar("robot_features", default=None)


@contextlib.contextmanager
def loading_for_robot(features: dict | None) -> Iterator[None]:
    """Within it, ``SafetyFilteredPolicy.from_pretrained`` called without a ``dataset_meta`` loads for a robot
    with these LeRobot ``features`` (as ``dataset_meta`` with them would); ``None``: as without it. For code
    that loads through a call it does not own: LeRobot's policy server calls ``from_pretrained(path)``."""
    token = _ROBOT_FEATURES.set(features)
    try:
        yield
    finally:
        _ROBOT_FEATURES.reset(token)


class ActionFilter(Protocol):
    """A per-step filter of a batch of reference actions (iDBF-QP or a sampling baseline)."""

    networks: tuple[nn.Module, ...]  # the nn.Modules it evaluates (registered so .eval()/.to() reach them)

    def filter(self, batch: Batch, u_ref: torch.Tensor) -> tuple[torch.Tensor, FilterDiagnostics]:
        """``u_ref (B, m)`` env units -> applied ``u (B, m)`` and diagnostics."""
        ...

    def reset(self, env_ids: torch.Tensor | list[int] | None = None) -> None:
        """Start new episodes (all envs, or the listed ones)."""
        ...


class SafetyFilteredPolicy(PreTrainedPolicy):
    """A base policy whose actions pass through an ``ActionFilter`` before reaching the env.

    Args:
        config: ``SafetyFilteredConfig``.
        base_policy: a LeRobot ``PreTrainedPolicy`` (its ``select_action`` is called) or any callable
            ``batch -> (B, m) action``.
        action_filter: the filter (``IDBFQPFilter``, ``BCDensityFilter``, ``EnsembleVarianceFilter``).
        base_preprocessor, base_postprocessor: the base policy's processors (e.g. from
            ``make_pre_post_processors``); identity when None.
        robot: the entities a LeRobot robot loop logs (its cameras, state and action names), for the live
            view's layout and action names; ``None`` outside a robot loop.
    """

    config_class = SafetyFilteredConfig
    name = "safety_filtered"

    def __init__(
        self,
        config: SafetyFilteredConfig,
        base_policy: PreTrainedPolicy | Callable[[Batch], torch.Tensor],
        action_filter: ActionFilter,
        base_preprocessor: Callable[[Batch], Batch] | None = None,
        base_postprocessor: Callable[[torch.Tensor], torch.Tensor] | None = None,
        robot: RobotKeys | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(config)
        self.base_policy = base_policy
        self.action_filter = action_filter
        self.filter_networks = nn.ModuleList(action_filter.networks)
        self.base_preprocessor = base_preprocessor
        self.base_postprocessor = base_postprocessor
        self.last_diagnostics: FilterDiagnostics | None = None
        self.last_chunk_diagnostics: ChunkDiagnostics | None = None  # of the latest predict_action_chunk
        self.world_model_step: WorldModelStep | None = (
            None  # a chunk's imagined step, made at the first chunk
        )
        self.episode_statistics: dict[str, Any] = _empty_statistics()
        self.live_view = None if config.rerun.mode == "off" else _make_live_view(config, action_filter, robot)
        # Loops such as lerobot-eval never reset after their last batch: log it when the policy goes away.
        weakref.finalize(self, _log_statistics, self.episode_statistics, config.log_statistics)

    @classmethod
    def from_barrier_model(
        cls,
        base_policy: PreTrainedPolicy | Callable[[Batch], torch.Tensor],
        barrier_model: LatentBarrierModel,
        config: SafetyFilteredConfig,
        base_preprocessor: Callable[[Batch], Batch] | None = None,
        base_postprocessor: Callable[[torch.Tensor], torch.Tensor] | None = None,
        robot: RobotKeys | None = None,
    ) -> SafetyFilteredPolicy:
        """The paper's setting: ``base_policy`` filtered by the iDBF-QP of ``barrier_model``
        (``make_idbf_filter``; the config's ``None`` fields, the action box included, are the checkpoint's)."""
        base_dim = policy_action_dim(base_policy)
        if base_dim is not None:
            check_action_dim(base_dim, barrier_model.action_dim, "the base policy", "the barrier model")
        action_filter = make_idbf_filter(barrier_model, config)
        return cls(config, base_policy, action_filter, base_preprocessor, base_postprocessor, robot)

    def _save_pretrained(self, save_directory: Path) -> None:
        """The config (pointing at ``base_policy/`` and ``barrier/``), the wrapper's processors and each part
        as its own checkpoint."""
        barrier = getattr(self.action_filter, "model", None)
        if not isinstance(self.action_filter, IDBFQPFilter) or not isinstance(barrier, PreTrainedPolicy):
            raise ValueError(
                "only an iDBF-QP filter of a PreTrainedPolicy barrier model (an idbf) can be saved"
            )
        if not isinstance(self.base_policy, PreTrainedPolicy):
            raise ValueError(
                "the base policy must be a LeRobot PreTrainedPolicy to be saved, not a plain callable"
            )
        save_directory = Path(save_directory)
        config = dataclasses.replace(
            self.config,
            base_policy_path=BASE_POLICY_DIR,
            barrier_model_path=BARRIER_DIR,
            pretrained_path=None,
        )
        config.save_pretrained(save_directory)
        for pipeline in make_safety_filtered_pre_post_processors(config):
            pipeline.save_pretrained(save_directory)
        self.base_policy.save_pretrained(save_directory / BASE_POLICY_DIR)
        for processor in (self.base_preprocessor, self.base_postprocessor):
            if callable(getattr(processor, "save_pretrained", None)):  # a LeRobot processor pipeline
                processor.save_pretrained(save_directory / BASE_POLICY_DIR)
        barrier.save_pretrained(save_directory / BARRIER_DIR)

    @classmethod
    def from_pretrained(  # type: ignore[override]
        cls,
        pretrained_name_or_path: str | Path,
        *,
        config: SafetyFilteredConfig | None = None,
        **kwargs: Any,
    ) -> SafetyFilteredPolicy:
        """A filtered policy saved by ``save_pretrained`` (a folder or a hub repo id): its config, base
        policy (with its processors) and barrier model. ``config``: the saved config with overrides (what
        ``lerobot-eval --policy.path=... --policy.b0=...`` passes); default: the saved one.
        ``dataset_meta``: the ``LeRobotDatasetMetadata`` LeRobot's ``make_policy`` passes (``lerobot-record``
        passes the dataset it records a robot into): the robot is checked against the filter
        (``match_robot_features``); without it, the features of an enclosing ``loading_for_robot``."""
        # filters never import policies at module level
        from idbf_lr.policies.loading import load_policy, resolve_checkpoint

        path = resolve_checkpoint(pretrained_name_or_path)
        if config is None:
            config = PreTrainedConfig.from_pretrained(path)
        if not isinstance(config, SafetyFilteredConfig):
            raise ValueError(
                f"'{pretrained_name_or_path}' holds a '{getattr(config, 'type', '?')}' policy, not 'safety_filtered'"
            )
        if not (config.base_policy_path and config.barrier_model_path):
            raise ValueError(
                f"'{pretrained_name_or_path}' names no base_policy_path / barrier_model_path: save it with "
                "save_pretrained or `idbf-lr wrap`"
            )
        features = getattr(kwargs.get("dataset_meta"), "features", None) or _ROBOT_FEATURES.get()
        robot = match_robot_features(config, features) if features else None
        base = load_policy(resolve_checkpoint(config.base_policy_path, path), device=config.device or "cpu")
        barrier = load_policy(resolve_checkpoint(config.barrier_model_path, path), "idbf", processors=False)
        policy = cls.from_barrier_model(
            base.policy, barrier.policy, config, base.preprocessor, base.postprocessor, robot
        )
        if features:
            check_robot_actions(features, len(policy.action_filter.settings.action_low))
        return policy

    def reset(self, env_ids: torch.Tensor | list[int] | None = None) -> None:
        """Call at every env reset: clears the base policy's queues and the filter's latent state.

        ``env_ids``: only these envs of the batch start afresh in the filter (a vector env that
        auto-resets one env); the base policy is then left alone, since LeRobot policies reset as a whole.
        """
        if env_ids is not None:
            self.action_filter.reset(env_ids)
            return
        self._log_episode_statistics()
        if self.live_view is not None:
            self.live_view.new_episode()
        reset = getattr(self.base_policy, "reset", None)
        if callable(reset):
            reset()
        self.action_filter.reset()

    def _log_episode_statistics(self) -> None:
        """One INFO line per batch of episodes (what ``lerobot-eval`` users read: its loop keeps no policy
        info), then start counting afresh (in place: the finalizer holds the same dict)."""
        _log_statistics(self.episode_statistics, self.config.log_statistics)
        self.episode_statistics.update(_empty_statistics())

    def reference_action(self, batch: Batch) -> torch.Tensor:
        """The base policy's action ``u_ref (B, m)`` in env units."""
        base_batch = self.base_preprocessor(dict(batch)) if self.base_preprocessor else batch
        select = getattr(self.base_policy, "select_action", None)
        action = select(base_batch) if callable(select) else self.base_policy(base_batch)
        if self.base_postprocessor is not None:
            action = self.base_postprocessor(action)
        action = torch.as_tensor(action)
        return action.unsqueeze(0) if action.ndim == 1 else action

    def filter_step(self, batch: Batch) -> tuple[torch.Tensor, FilterDiagnostics]:
        """One filtered step: ``u (B, m)`` env units, and its ``FilterDiagnostics``."""
        u_ref = self.reference_action(batch)
        u, diagnostics = self.action_filter.filter(batch, u_ref)
        self.last_diagnostics = diagnostics
        _count(self.episode_statistics, diagnostics)
        if self.live_view is not None:
            self.live_view.log_step(batch, diagnostics)
        return u, diagnostics

    def select_action(self, batch: Batch, **kwargs: Any) -> torch.Tensor:
        """``PreTrainedPolicy`` API: the filtered action ``(B, m)``; diagnostics in ``last_diagnostics``."""
        return self.filter_step(batch)[0]

    def reference_chunk(self, batch: Batch) -> torch.Tensor:
        """The base policy's chunk ``u_ref (B, T, m)`` in env units: its ``predict_action_chunk`` after its
        preprocessor, each action ``(B, m)`` through its postprocessor (as ``select_action``'s and LeRobot's
        policy server do). A base without ``predict_action_chunk`` (a plain callable) or whose chunk is
        ``(B, m)`` gives a chunk of one action."""
        base_batch = self.base_preprocessor(dict(batch)) if self.base_preprocessor else batch
        base_batch = add_to_observation_history(self.base_policy, base_batch)
        predict = getattr(self.base_policy, "predict_action_chunk", None)
        chunk = torch.as_tensor(predict(base_batch) if callable(predict) else self.base_policy(base_batch))
        if chunk.ndim == 1:  # (m,): one env, one action
            chunk = chunk[None, None]
        elif chunk.ndim == 2:  # (B, m): one action
            chunk = chunk[:, None]
        elif chunk.ndim != 3:
            raise ValueError(f"the base policy's chunk must be (B, T, m), got {tuple(chunk.shape)}")
        if self.base_postprocessor is None:
            return chunk
        actions = [torch.as_tensor(self.base_postprocessor(chunk[:, t])) for t in range(chunk.shape[1])]
        return torch.stack([a.unsqueeze(0) if a.ndim == 1 else a for a in actions], dim=1)

    def predict_action_chunk(self, batch: Batch, **kwargs: Any) -> torch.Tensor:
        """``PreTrainedPolicy`` API: the base policy's chunk filtered as a whole, ``(B, T, m)`` env units
        (``idbf_lr.filters.chunks.filter_chunk``): action 0 filtered on this observation as ``select_action``
        filters it (and committed to the filter's latent as it commits it), each later action projected at the
        latent the world model imagines under the filtered actions before it; a fallback where an imagined
        latent leaves the data. Diagnostics: ``last_chunk_diagnostics`` (``ChunkDiagnostics``: B, statuses and
        actions along the chunk) and ``last_diagnostics`` (the observed step's). A base policy without
        ``predict_action_chunk``, or whose chunk is ``(B, m)``, gives a chunk of one: ``(B, 1, m)``.

        The chunk trusts the world model's imagination for ``T - 1`` steps; ``select_action`` re-encodes every
        real observation (docs/filtering.md, "Whole action chunks")."""
        u_ref = self.reference_chunk(batch)
        check_chunk_filter(self.action_filter, u_ref.shape[1])  # before the base's chunk reaches the state
        if u_ref.shape[1] > 1 and self.world_model_step is None:
            self.world_model_step = WorldModelStep(self.action_filter.model, trace=self.config.trace)
        u, chunk = filter_chunk(self.action_filter, batch, u_ref, self.world_model_step)
        self.last_diagnostics = chunk.first
        self.last_chunk_diagnostics = chunk
        _count(self.episode_statistics, chunk.first)
        _count_chunk(self.episode_statistics, chunk)
        if self.live_view is not None:
            self.live_view.log_step(batch, chunk.first)
        return u

    def forward(self, batch: Batch) -> tuple[torch.Tensor, dict | None]:
        raise NotImplementedError("SafetyFilteredPolicy is not trained; train the base policy and the iDBF")

    def get_optim_params(self) -> dict:
        raise NotImplementedError("SafetyFilteredPolicy is not trained; train the base policy and the iDBF")


def add_to_observation_history(policy: Any, batch: Batch) -> Batch:
    """Put one observation (its preprocessed ``batch``) into the history of a LeRobot policy that keeps one.

    LeRobot 0.4.4's Diffusion and VQ-BeT ``predict_action_chunk`` stack the last ``n_obs_steps`` observations
    of their queues, which only their ``select_action`` fills; called first (as a policy server or a chunked
    filter calls it) it finds them empty. This adds the observation as their ``select_action`` does (the
    first one copied ``n_obs_steps`` times, the cameras stacked under ``observation.images``) and returns the
    batch their ``predict_action_chunk`` expects. Any other policy gets ``batch`` back untouched.
    """
    queues = getattr(policy, "_queues", None)
    if getattr(policy, "name", None) not in HISTORY_POLICY_TYPES or not isinstance(queues, dict):
        return batch
    from lerobot.policies.utils import populate_queues
    from lerobot.utils.constants import ACTION, OBS_IMAGES

    batch = {key: value for key, value in batch.items() if key != ACTION}
    image_keys = list(policy.config.image_features)
    if image_keys:
        batch[OBS_IMAGES] = torch.stack([batch[key] for key in image_keys], dim=-4)
    policy._queues = populate_queues(queues, batch)
    return batch


def match_robot_features(config: SafetyFilteredConfig, features: dict[str, dict]) -> RobotKeys:
    """Check a LeRobot robot's dataset ``features`` against the filter and point the filter at its camera.

    The filter's ``image_key`` must be one of the robot's cameras (``observation.images.<name>``); the
    default ``observation.image`` (a single-camera env's key) reads the robot's camera when it has exactly
    one. The camera's frames must have the size the barrier was trained on. On success ``config.image_key``
    and the visual key of ``config.input_features`` name the robot's camera (what LeRobot's own feature
    check compares); otherwise a one-line ``ValueError`` says what to change. Returns the robot's keys for
    the live view.
    """
    cameras = [key for key, ft in features.items() if ft.get("dtype") in ("image", "video")]
    key = config.image_key
    if key not in cameras:
        if key == SINGLE_CAMERA_KEY and len(cameras) == 1:
            logger.info("safety filter: reading the barrier's image %s from the robot's %s", key, cameras[0])
            key = cameras[0]
        else:
            presents = ", ".join(cameras) if cameras else "no camera (is --dataset.video false?)"
            raise ValueError(
                f"the filter reads its camera from '{config.image_key}', the robot presents {presents}: "
                f"pass --policy.image_key={cameras[0] if cameras else ROBOT_CAMERA_PREFIX + '<camera>'}"
            )
    visual = {k: ft for k, ft in (config.input_features or {}).items() if ft.type is FeatureType.VISUAL}
    trained = next(iter(visual.values())).shape if visual else None  # (C, H, W)
    height, width, channels = features[key]["shape"]
    if trained is not None and tuple(trained) != (channels, height, width):
        c, h, w = trained
        raise ValueError(
            f"the robot's camera '{key}' gives {height}x{width}x{channels} frames, the barrier was trained on "
            f"{h}x{w}x{c}: set the camera to {w}x{h} or wrap a barrier trained on this camera's frames"
        )
    if visual and key not in visual:
        old = next(iter(visual))
        config.input_features = {(key if k == old else k): ft for k, ft in config.input_features.items()}
    config.image_key = key
    return RobotKeys.from_dataset_features(features)


def check_robot_actions(features: dict[str, dict], box_dims: int) -> None:
    """A one-line ``ValueError`` when a robot's dataset ``features["action"]`` has another number of
    dimensions than the filter's action box (``box_dims``)."""
    action = features.get("action")
    if action is None:
        return
    dims, names = int(action["shape"][0]), action.get("names") or []
    if dims != box_dims:
        raise ValueError(
            f"the robot takes {dims}-dim actions ({', '.join(map(str, names))}), the filter's action box has "
            f"{box_dims} dims: wrap a barrier trained on this robot's actions"
        )


def _make_live_view(
    config: SafetyFilteredConfig, action_filter: ActionFilter, robot: RobotKeys | None
) -> LiveFilterView:
    settings = getattr(action_filter, "settings", None)
    margin = float(settings.class_k.b0) if settings is not None else None
    dims = len(settings.action_low) if settings is not None else len(config.action_low or ())
    names = robot.action_names if robot is not None and robot.action_names else ()
    if len(names) != dims:
        names = tuple(f"u{i}" for i in range(dims))
    return LiveFilterView(config.rerun, names, margin, config.image_key, robot)


def policy_action_dim(policy: object) -> int | None:
    """``m`` of a LeRobot policy's ``output_features["action"]``; ``None`` when it declares none."""
    features = getattr(getattr(policy, "config", None), "output_features", None) or {}
    action = features.get("action")
    return int(action.shape[0]) if action is not None else None


def _log_statistics(stats: dict[str, Any], enabled: bool) -> None:
    """Log ``episode_statistics`` as one line, if any step was taken since the last one."""
    if not (enabled and stats["env_steps"]):
        return
    steps = stats["env_steps"]
    statuses = ", ".join(f"{name} {count}" for name, count in sorted(stats["status_counts"].items()))
    logger.info(
        "safety filter: %d env steps, action changed on %d (%.1f %%): by the barrier on %d (%.1f %%), by the "
        "action box alone on %d, by a fallback on %d; summed intervention %.2f; %s",
        steps,
        stats["intervened"],
        100.0 * stats["intervened"] / steps,
        stats["barrier_acted"],
        100.0 * stats["barrier_acted"] / steps,
        stats["status_counts"][FilterStatus.CLAMPED.name],
        stats["fallback"],
        stats["intervention_sum"],
        statuses,
    )
    if stats["chunks"]:
        logger.info(
            "safety filter: %d action chunks (the env steps above count their first actions): of the %d "
            "imagined actions after them the filter changed %d, by a fallback %d",
            stats["chunks"],
            stats["imagined_actions"],
            stats["imagined_changed"],
            stats["imagined_fallback"],
        )


def _empty_statistics() -> dict[str, Any]:
    return {
        "env_steps": 0,
        "intervened": 0,
        "barrier_acted": 0,
        "fallback": 0,
        "intervention_sum": 0.0,
        "status_counts": Counter(),
        "chunks": 0,  # predict_action_chunk calls; their first actions count as env steps above
        "imagined_actions": 0,  # the chunks' actions after the first (projected at imagined latents)
        "imagined_changed": 0,
        "imagined_fallback": 0,
    }


def _count(stats: dict[str, Any], diagnostics: FilterDiagnostics) -> None:
    """Add one filter step of a batch to the running ``episode_statistics``."""
    stats["env_steps"] += int(diagnostics.status.numel())
    stats["intervened"] += int(diagnostics.intervened.sum())
    stats["barrier_acted"] += int(diagnostics.barrier_acted.sum())
    stats["fallback"] += int(falls_back(diagnostics.status.numpy()).sum())
    finite = diagnostics.intervention[torch.isfinite(diagnostics.intervention)]
    stats["intervention_sum"] += float(finite.sum())
    for code in diagnostics.status.tolist():
        stats["status_counts"][FilterStatus(int(code)).name] += 1


def _count_chunk(stats: dict[str, Any], chunk: ChunkDiagnostics) -> None:
    """Add a chunk's imagined actions (all but the first, which ``_count`` counts) to ``episode_statistics``."""
    stats["chunks"] += 1
    stats["imagined_actions"] += int(chunk.status[:, 1:].numel())
    stats["imagined_changed"] += int(chunk.changed[:, 1:].sum())
    stats["imagined_fallback"] += int(chunk.fallback[:, 1:].sum())
