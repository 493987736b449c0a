"""The ``restruct`` policy: a PMM skeleton tracked at every step, driving the attention controller.

As ACT's ``ACTPolicy`` wraps ``ACT``, ``RestructPolicy`` (the LeRobot API, ``with_skeleton``, ``steer``)
wraps a ``RestructController`` (``controller.py``: encoders, attention, residual, clamp). The policy
tracks each env's PMM state with ``skeleton.tracker.PMMTracker``: in state ``q_t`` the observation's
symbol is the 1-NN over the alphabet's stored features of the symbols with an edge out of ``q_t``; the
edge ``(q_t, symbol) -> q_{t+1}`` is active at ``t``, and its action list is what the controller attends
over. Training replays every episode the same way (``policy_skeleton.frame_active_edges``).

The skeleton lives in ``config.skeleton`` (plain JSON, saved in ``config.json``); everything derived from
it is rebuilt at construction in non-persistent buffers, so ``model.safetensors`` holds only the learned
parameters and a policy with a new (steered) skeleton (``with_skeleton``) has bit-identical weights.
"""

from __future__ import annotations

import copy
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812  (the usual torch alias)
from lerobot.configs import FeatureType, NormalizationMode
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_STATE
from torch import Tensor, nn

from .configuration_restruct import RestructConfig, load_pretrained_config
from .controller import RestructController
from .policy_skeleton import episode_behaviour_groups, frame_active_edges, resolve_skeleton, skeleton_from_json
from .skeleton import Skeleton, SkeletonError
from .skeleton.tracker import NO_EDGE, PMMTracker

if TYPE_CHECKING:  # annotations only: steering is an upper layer, imported lazily where it runs
    from .steering.options import SteerOptions
    from .steering.pipeline import SteerResult

IMAGE_CHANNELS = 3  # an image skeleton's encoder reads RGB frames (skeleton/extract/transform.py)
NORMALIZER_EPS = 1e-8  # LeRobot's NormalizerProcessorStep eps (the pre-processor's default)
CONTROLLER_PREFIX = "controller."  # parameter names in model.safetensors; older checkpoints have none


def _add_controller_prefix(
    module: nn.Module, state_dict: dict[str, Tensor], prefix: str, *args: Any, **kwargs: Any
) -> None:
    """``load_state_dict`` pre-hook: a checkpoint saved before the controller was its own module (weights
    named ``state_encoder.0.weight``, ...) loads under the new names (``controller.state_encoder.0.weight``)."""
    for key in [k for k in state_dict if k.startswith(prefix) and not k.startswith(prefix + CONTROLLER_PREFIX)]:
        state_dict[prefix + CONTROLLER_PREFIX + key[len(prefix) :]] = state_dict.pop(key)


def _check_image_skeleton_inputs(
    keys: list[str], inputs: dict[str, Any], joined_key: str | None = None, joined_dim: int = 0
) -> None:
    """Refuse a policy config whose inputs lack the image skeleton's camera, or have it with other channels, or
    lack the state it joins (``extraction.image.with_state``), or have that state with another width."""
    expected = 1 if joined_key is None else 2
    if len(keys) != expected or (joined_key is not None and keys[1] != joined_key):
        joined = "" if joined_key is None else f" joined with {joined_key!r}"
        raise SkeletonError(
            f"an image skeleton reads one camera{joined}, but this one names the feature keys {keys}; re-extract "
            "it (`lerobot-restruct extract` with extraction.feature_type=image)"
        )
    if not inputs:
        return
    if joined_key is not None:
        state = inputs.get(joined_key)
        if state is None:
            raise SkeletonError(
                f"the skeleton's features join the camera's with {joined_key!r} (extraction.image.with_state=true), "
                f"but this policy has no {joined_key!r} input (its inputs: {sorted(inputs)}). Train on a dataset "
                f"that records {joined_key!r}, or extract the skeleton with extraction.image.with_state=false"
            )
        if int(np.prod(state.shape)) != joined_dim:
            raise SkeletonError(
                f"the skeleton joins {joined_key!r} of {joined_dim} dims, but this policy's {joined_key!r} has shape "
                f"{tuple(state.shape)}; the skeleton was extracted from another dataset: re-extract it from this one"
            )
    camera = keys[0]
    feature = inputs.get(camera)
    if feature is None or feature.type is not FeatureType.VISUAL:
        cameras = sorted(k for k, f in inputs.items() if f.type is FeatureType.VISUAL)
        raise SkeletonError(
            f"the skeleton's features are computed from the camera {camera!r} (extraction.feature_type=image), but "
            f"this policy has no such camera input (its cameras: {cameras or 'none'}; inputs: {sorted(inputs)}). "
            f"Train on a dataset that records {camera!r} (`lerobot-restruct generate --pixels`), or use a skeleton "
            "of state features (--policy.extraction.feature_type=state)"
        )
    if int(feature.shape[0]) != IMAGE_CHANNELS:
        raise SkeletonError(
            f"the camera {camera!r} has {int(feature.shape[0])} channels (shape {tuple(feature.shape)}), but the "
            f"skeleton's image encoder was trained on RGB frames ({IMAGE_CHANNELS} channels); train on the dataset "
            "the skeleton was extracted from, or extract the skeleton from this dataset"
        )


def _reads_images(transform: nn.Module | None) -> bool:
    """Whether ``transform`` is an image skeleton's (``ImageFeatureTransform``: it reads the camera tensor)."""
    return bool(getattr(transform, "reads_images", False))


def _visual_mode(config: RestructConfig) -> NormalizationMode:
    """How the pre-processor normalises camera frames (``normalization_mapping["VISUAL"]``)."""
    return NormalizationMode(config.normalization_mapping.get(FeatureType.VISUAL.value, NormalizationMode.IDENTITY))


def _pixels_unnormalised(config: RestructConfig) -> bool:
    """Whether the pre-processor leaves camera frames as LeRobot gives them ([0, 1]): no statistics needed."""
    return _visual_mode(config) == NormalizationMode.IDENTITY


def pixel_unnormalisation(
    config: RestructConfig, camera: str, dataset_stats: dict[str, dict[str, Any]] | None
) -> tuple[Tensor, Tensor]:
    """Per-channel ``(scale, shift)`` with ``x01 = x * scale + shift``: the inverse of what the pre-processor's
    normaliser (LeRobot's ``NormalizerProcessorStep``, same statistics, same eps) does to ``camera``'s frames."""
    mode = _visual_mode(config)
    stats = (dataset_stats or {}).get(camera)
    ones, zeros = torch.ones(IMAGE_CHANNELS), torch.zeros(IMAGE_CHANNELS)
    if mode == NormalizationMode.IDENTITY or stats is None:  # the normaliser leaves a key without stats as is
        return ones, zeros

    def stat(name: str) -> Tensor:
        if name not in stats:
            raise SkeletonError(
                f"the dataset's statistics of {camera!r} have no {name!r}, which {mode.value} normalisation needs; "
                "recompute the dataset's stats or set --policy.normalization_mapping='{\"VISUAL\": \"IDENTITY\"}'"
            )
        return torch.as_tensor(np.asarray(stats[name]), dtype=torch.float32).reshape(-1).expand(IMAGE_CHANNELS)

    if mode == NormalizationMode.MEAN_STD:  # (x - mean) / (std + eps)
        return stat("std") + NORMALIZER_EPS, stat("mean").clone()
    bounds = {NormalizationMode.MIN_MAX: ("min", "max"), NormalizationMode.QUANTILES: ("q01", "q99"),
              NormalizationMode.QUANTILE10: ("q10", "q90")}
    if mode not in bounds:
        raise SkeletonError(f"restruct's image skeleton cannot undo the {mode.value} normalisation of {camera!r}; "
                            "use MEAN_STD, MIN_MAX, QUANTILES, QUANTILE10 or IDENTITY for VISUAL")
    low, high = (stat(name) for name in bounds[mode])
    width = high - low
    width = torch.where(width == 0, torch.full_like(width, NORMALIZER_EPS), width)  # 2 (x - low) / width - 1
    return width / 2, low + width / 2


class RestructPolicy(PreTrainedPolicy):
    """ReStruct as a LeRobot policy: PMM skeleton tracking + attention/residual/clamp controller.

    Args:
        config: the policy config; ``config.skeleton`` (or ``skeleton_path``) gives the skeleton.
            Without either, ``dataset_meta`` must be given and the skeleton is extracted from it.
        dataset_stats: unused (normalisation happens in the processors and with the alphabet's stats).
        dataset_meta: the training dataset's metadata (``lerobot-train`` passes it): the source for
            extraction and for each training frame's active edge.
        skeleton: the parsed ``config.skeleton``, when the caller has it (``with_skeleton``).
    """

    config_class = RestructConfig
    name = "restruct"

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path: Any, *, config: Any = None, **kwargs: Any) -> RestructPolicy:
        """LeRobot's ``from_pretrained``, with the config read by ``load_pretrained_config`` (no leaked temp file)."""
        if config is None:  # the keyword arguments reach the config loader as in LeRobot's own from_pretrained
            config = load_pretrained_config(pretrained_name_or_path, **kwargs)
        return super().from_pretrained(pretrained_name_or_path, config=config, **kwargs)

    def __init__(
        self,
        config: RestructConfig,
        dataset_stats: dict[str, dict[str, Tensor]] | None = None,
        dataset_meta: Any | None = None,
        skeleton: Skeleton | None = None,
        **kwargs: Any,
    ) -> None:
        if not isinstance(config, RestructConfig):
            kind = getattr(config, "type", None) or type(config).__name__
            raise SkeletonError(
                f"the checkpoint is a {kind!r} policy, not a restruct policy, so it has no skeleton to run or steer; "
                "load it with its own policy class (lerobot-eval --policy.path=... picks it from config.json), or "
                "train a restruct policy (lerobot-train --policy.type=restruct)"
            )
        super().__init__(config)
        config.validate_features()
        from .evaluate import refuse_policy_of_another_task  # lazy: an upper layer, as steering

        refuse_policy_of_another_task(config)  # lerobot-eval --env.type=<task>: a policy of another task stops here
        self.config = config
        # ``skeleton``: the already-parsed form of ``config.skeleton`` (with_skeleton passes it, so
        # steering does not parse back the JSON it just wrote).
        skeleton = resolve_skeleton(config, dataset_meta) if skeleton is None else skeleton
        transform = self._setup_skeleton(skeleton)
        if _reads_images(transform) and (dataset_stats is not None or _pixels_unnormalised(config)):
            # Else (a checkpoint, with_skeleton) the state dict brings the statistics.
            transform.set_pixel_normalisation(*pixel_unnormalisation(config, self.feature_keys[0], dataset_stats))

        cfg = config
        image_keys = sorted(cfg.image_features) if cfg.use_images and cfg.input_features else []
        channels = {cfg.image_features[k].shape[0] for k in image_keys}
        if len(channels) > 1:
            raise ValueError(f"restruct's CNN needs one channel count for all cameras, got {sorted(channels)}")
        frame_edge = frame_episode = episode_group = None
        if dataset_meta is not None and getattr(dataset_meta, "root", None) is not None:
            frame_edge, frame_episode = frame_active_edges(
                self.skeleton, self.tracker, dataset_meta.root, with_episodes=True
            )
            if cfg.list_same_behaviour > 0:
                episode_group = episode_behaviour_groups(dataset_meta.root, self.skeleton, frame_edge, frame_episode)
        self.controller = RestructController(
            cfg,
            self.skeleton,
            self.feature_keys,
            image_keys,
            image_channels=channels.pop() if channels else 3,
            feature_transform=transform,
            frame_edge=frame_edge,
            frame_episode=frame_episode,
            episode_group=episode_group,
        )
        self.register_load_state_dict_pre_hook(_add_controller_prefix)
        self.__dict__["_base"] = None  # not a submodule: the unsteered policy, set by steering
        self.reset()

    # -- skeleton-derived state ------------------------------------------------------------------
    def _setup_skeleton(self, skeleton: Skeleton) -> nn.Module | None:
        """Check the skeleton against the config's inputs and outputs; set its feature keys and the tracker.

        Returns the skeleton's feature transform (relative / learned features), ``None`` for plain features.
        """
        self.skeleton = skeleton
        alphabet = skeleton.alphabet
        keys = list(skeleton.feature_keys)
        inputs = self.config.input_features or {}
        # Skeletons of relative / learned / image features recompute them from the raw keys or the camera
        # (skeleton/extract/transform.py).
        from .skeleton.extract.transform import feature_transform  # lazy: the extraction package pulls sklearn

        transform = feature_transform(skeleton.meta)
        if _reads_images(transform):
            _check_image_skeleton_inputs(keys, inputs, transform.joined_key, transform.joined_dim)
        if not keys:  # older skeletons: the state then env-state inputs, in that order
            keys = [k for k in (OBS_STATE, OBS_ENV_STATE) if k in inputs]
            if not keys:
                raise SkeletonError(
                    "the skeleton names no feature_keys and the config has no observation.state / "
                    "observation.environment_state input to take them from"
                )
            skeleton.feature_keys = keys
        if inputs:
            missing = [k for k in keys if k not in inputs]
            if missing:
                raise SkeletonError(
                    f"the skeleton's feature keys {missing} are not inputs of this policy ({sorted(inputs)}); "
                    "the skeleton was extracted from a dataset with other observations"
                )
            dim = sum(int(np.prod(inputs[k].shape)) for k in keys)
            if _reads_images(transform):
                pass  # the camera was checked above; its features have the encoder's width
            elif transform is not None and dim != transform.in_dim:
                raise SkeletonError(
                    f"the inputs {keys} have {dim} dims in total but the skeleton's feature transform reads "
                    f"{transform.in_dim}"
                )
            elif dim != alphabet.dim and transform is None:
                raise SkeletonError(
                    f"the inputs {keys} have {dim} dims in total but the skeleton's alphabet has {alphabet.dim}"
                )
            ctrl = skeleton.meta.get("controller")
            if ctrl is not None:
                fmap = ctrl.get("feature_map")  # the controller's map reads the raw inputs; "state" is them
                reads = sum(int(v) for v in fmap["dims"]) if fmap is not None else skeleton.controller_dim
                if reads != dim:
                    raise SkeletonError(
                        f"the inputs {keys} have {dim} dims in total but the skeleton's controller features "
                        f"(extraction.controller_features={ctrl.get('features')!r}) read {reads}; the skeleton was "
                        "extracted from a dataset with other observations"
                    )
        if _reads_images(transform) and transform.out_dim != alphabet.dim:
            raise SkeletonError(
                f"the skeleton's image encoder gives {transform.out_dim} features but its alphabet has {alphabet.dim}; "
                "the skeleton is corrupt: re-extract it (`lerobot-restruct extract --extraction.feature_type=image`)"
            )
        self.feature_keys = keys
        self.feature_dim = alphabet.dim
        self.controller_dim = skeleton.controller_dim
        self.action_dim = skeleton.action_dim
        out = self.config.output_features or {}
        if ACTION in out and int(np.prod(out[ACTION].shape)) != self.action_dim:
            raise SkeletonError(
                f"the skeleton's actions have {self.action_dim} dims but the policy outputs {tuple(out[ACTION].shape)}"
            )
        self.tracker = PMMTracker(skeleton)
        return transform

    # -- LeRobot API -----------------------------------------------------------------------------
    def get_optim_params(self) -> Any:
        """The parameters the optimiser updates (all learned ones)."""
        return self.parameters()

    def reset(self) -> None:
        """Back to ``q0`` for every env (the batch size is learnt at the next ``select_action``)."""
        self._states: list[int] | None = None
        self._last_edges: list[int] | None = None

    @property
    def current_states(self) -> list[str] | None:
        """The PMM state of each env (``None`` right after ``reset``)."""
        return None if self._states is None else [self.tracker.states[s] for s in self._states]

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict[str, float]]:
        """Behaviour-cloning loss on a training batch; each frame's active edge is looked up by its ``index``."""
        edge, idx = self.controller.training_edges(batch)
        z = self.controller.control_features(batch)
        keep = self.controller.list_dropout(edge, idx)
        a, a_raw, a_prt, lo, hi = self.controller(z, self.controller.context(batch), edge, keep)
        target = batch[ACTION].reshape(a.shape).to(a.dtype)
        dist = F.mse_loss if self.config.loss == "mse" else F.l1_loss
        if self.config.use_attention_clamp:
            # The clamped action can only reach the list's range, so a_raw is trained towards the demo
            # action projected onto that range. (A straight-through clamp on the raw target diverges: for
            # demo actions outside the range it pushes a_raw outwards forever without changing the output.)
            goal = torch.maximum(torch.minimum(target, hi), lo)
            loss_act = dist(a_raw, goal)
        else:
            loss_act = dist(a_raw, target)
        loss_prt = dist(a_prt, target)
        loss = loss_act + self.config.prototype_loss_weight * loss_prt
        with torch.no_grad():
            mse = F.mse_loss(a, target).item()
            mse_prt = F.mse_loss(a_prt, target).item()
        return loss, {"loss": float(loss.item()), "mse": mse, "mse_prt": mse_prt}

    def _active_edges(self, z: Tensor, zc: Tensor | None = None) -> Tensor:
        """Advance every env's PMM state by one step and return the active edge ids ``[B]``.

        ``zc``: the controller's features, where they are the skeleton's own (they read the sub-clusters of a
        split the alphabet's features cannot see: ``PMMTracker``)."""
        b = z.shape[0]
        if self._states is not None and len(self._states) != b:
            # Restarting the tracker at q0 here would silently forget where every env is in its task.
            raise RuntimeError(
                f"the batch size changed from {len(self._states)} to {b} during an episode; restruct tracks each "
                "env's skeleton state, so call policy.reset() when starting new episodes with another batch size"
            )
        if self._states is None:
            self._states = [self.tracker.initial] * b
            self._last_edges = [NO_EDGE] * b
        assert self._last_edges is not None
        z_np = z.detach().to("cpu", torch.float32).numpy()
        zc_np = None if zc is None else zc.detach().to("cpu", torch.float32).numpy()
        edges = self._last_edges
        for i in range(b):
            e, self._states[i] = self.tracker.step(self._states[i], z_np[i], None if zc_np is None else zc_np[i])
            if e == NO_EDGE:  # a state without outgoing edges holds the last edge
                continue
            if edges[i] != NO_EDGE and self.tracker.is_dead_end(self._states[i]):
                # A goal state read early: the entering edge's list is the demos' hold action, which would stall
                # the rollout; keep the edge it was on (BENCHMARKS.md, "Dead ends").
                continue
            edges[i] = e
        return torch.tensor(edges, dtype=torch.long, device=z.device)

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs: Any) -> Tensor:
        """One action per env as a chunk of length 1: ``[B, 1, A]`` (advances the PMM state)."""
        return self.select_action(batch)[:, None]

    def _check_batch(self, batch: Any) -> None:
        """Refuse an observation batch the controller would misread: not tensors, no batch dim, NaN or inf."""
        if not isinstance(batch, dict):
            raise TypeError(
                f"select_action takes a dict of observation tensors (e.g. {{'observation.state': tensor[B, D]}}), "
                f"got {type(batch).__name__}"
            )
        for key in self.feature_keys:
            value = batch.get(key)
            if value is None:
                continue  # the controller names the missing key
            if not isinstance(value, Tensor):
                raise TypeError(
                    f"observation {key!r} must be a torch tensor of shape [batch, ...], got {type(value).__name__}; "
                    "convert it with torch.as_tensor(x, dtype=torch.float32) (LeRobot's preprocessor does)"
                )
            if value.dim() < 2:
                raise ValueError(
                    f"observation {key!r} has shape {tuple(value.shape)}, without a batch dimension; restruct takes "
                    f"[batch, ...] (one row per env): pass x[None] for a single env"
                )
            if not bool(torch.isfinite(value).all()):
                bad = (~torch.isfinite(value.reshape(value.shape[0], -1))).any(1).nonzero().flatten().tolist()
                raise ValueError(
                    f"observation {key!r} holds NaN or infinite values (batch rows {bad}); the skeleton cannot "
                    "assign a symbol to them and the actions would be NaN. Check the env or sensor that produced them"
                )
        expected = {k: int(np.prod(self.config.input_features[k].shape)) for k in (self.config.input_features or {})}
        for key in self.feature_keys:
            value = batch.get(key)
            if isinstance(value, Tensor) and key in expected and int(np.prod(value.shape[1:])) != expected[key]:
                raise ValueError(
                    f"observation {key!r} has shape {tuple(value.shape)}, but this policy was trained on "
                    f"{tuple(self.config.input_features[key].shape)} per env; is it the policy for this task?"
                )

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs: Any) -> Tensor:
        """Track each env's PMM state, pick the active edge, and return the clamped action ``[B, A]``."""
        self._check_batch(batch)
        z = self.controller.features(batch)
        zc = self.controller.control_features(batch, z)
        edge = self._active_edges(z, zc if self.controller.own_features else None)
        return self.controller(zc, self.controller.context(batch), edge)[0]

    # -- skeleton swaps and steering --------------------------------------------------------------
    def with_skeleton(self, skeleton: Skeleton, keep_base: bool = True) -> RestructPolicy:
        """A new policy with ``skeleton`` and a deep copy of this policy's parameters (bit-identical).

        Args:
            skeleton: the new (e.g. steered) skeleton; its feature dimension and action dimension
                must match this policy's. The new policy keeps this object (its JSON goes into the
                new config): do not modify it afterwards.
            keep_base: remember this policy's base (``unsteer()`` returns it).
        """
        skeleton.validate()
        if skeleton.alphabet.dim != self.feature_dim or skeleton.action_dim != self.action_dim:
            raise SkeletonError(
                f"the new skeleton has features of {skeleton.alphabet.dim} dims and actions of "
                f"{skeleton.action_dim}; this policy needs {self.feature_dim} and {self.action_dim}"
            )
        if skeleton.controller_dim != self.controller_dim:
            raise SkeletonError(
                f"the new skeleton's controller reads features of {skeleton.controller_dim} dims; this policy's "
                f"controller was trained on {self.controller_dim}"
            )
        # The old skeleton JSON is replaced below: leave it out of the deep copy (memo maps it to None),
        # which is most of the time of a copy (steering latency).
        memo = {id(self.config.skeleton): None}
        if self.config.base_skeleton is not None:
            memo[id(self.config.base_skeleton)] = None
        config = copy.deepcopy(self.config, memo)
        config.skeleton = skeleton.to_json()
        config.skeleton_path = None
        # The unsteered skeleton travels in the steered checkpoint's config.json, so unsteer() works after
        # loading it (shared read-only with this policy's config: configs are never mutated in place).
        config.base_skeleton = (self.config.base_skeleton or self.config.skeleton) if keep_base else None
        new = type(self)(config, skeleton=skeleton)
        # strict: the parameters do not depend on the skeleton, so every key must match exactly.
        new.load_state_dict({k: v.detach().clone() for k, v in self.state_dict().items()}, strict=True)
        device = next(self.parameters()).device
        new.to(device)
        new.train(self.training)
        if keep_base:
            new.__dict__["_base"] = self.__dict__.get("_base") or self
        return new

    # What steering computed for this policy; set by the steering layer on the copy it returns.
    _steer_result: SteerResult | None = None

    def steer(self, preference: Any, options: SteerOptions | None = None, **overrides: Any) -> RestructPolicy:
        """A steered copy of this policy for ``preference`` (LTLf over clusters or task labels, or natural language).

        ``options`` holds the steering settings (``lerobot_restruct.steering.SteerOptions``); keyword ``overrides``
        of its fields (``vocabulary="clusters"``, ``replay="compositional"``, ...) apply on top, and an unknown
        keyword raises ``TypeError``. This policy is unchanged; ``steered.unsteer()`` returns it.
        """
        from . import steering  # lazy: steering is an upper layer

        return steering.steer_policy(self, preference, options, **overrides)

    @property
    def steer_result(self) -> SteerResult | None:
        """What steering computed for this policy (formula, DFA, replay, timings); ``None`` unless it was steered here.

        A steered policy loaded from a checkpoint has none (its ``steering.json`` records the same).
        """
        return self._steer_result

    def unsteer(self) -> RestructPolicy:
        """The base (unsteered) policy this one was steered from, or itself when it is not steered.

        A steered policy loaded from a checkpoint has no base object; its config's ``base_skeleton`` rebuilds
        the base (same weights, the unsteered skeleton).
        """
        base = self.__dict__.get("_base")
        if base is not None:
            return base
        if self.config.base_skeleton is None:
            return self
        sk = skeleton_from_json(self.config.base_skeleton, where="the policy config (config.json 'base_skeleton')")
        base = self.with_skeleton(sk, keep_base=False)
        self.__dict__["_base"] = base
        return base
