"""The skeleton layer: PMM data model, product with a DFA, replay, extraction. No torch outside extraction."""

from .alphabet import NOISE_SYMBOL, Alphabet, cluster_symbol
from .draw import GraphvizError, cluster_table, dfa_picture, pmm_to_dot, render, skeleton_picture
from .episodes import behaviour_signature
from .errors import SteeringError
from .phase import is_phase_skeleton, phase_name, phase_quotient
from .pmm import PMM, ActionItem, Edge, SkeletonError, Trajectory, fill_action_lists
from .product import product, product_state_name, split_product_state
from .refine import assignment_from_representatives, member_rows, refine_cluster, subcluster_symbol
from .replay import JOIN_MODES, REPLAY_MODES, Rejection, ReplayResult, product_without_replay, replay
from .skeleton import Skeleton

__all__ = [
    "JOIN_MODES",
    "NOISE_SYMBOL",
    "PMM",
    "REPLAY_MODES",
    "ActionItem",
    "Alphabet",
    "Edge",
    "GraphvizError",
    "Rejection",
    "ReplayResult",
    "Skeleton",
    "SkeletonError",
    "SteeringError",
    "Trajectory",
    "assignment_from_representatives",
    "behaviour_signature",
    "cluster_symbol",
    "cluster_table",
    "dfa_picture",
    "fill_action_lists",
    "is_phase_skeleton",
    "member_rows",
    "phase_name",
    "phase_quotient",
    "pmm_to_dot",
    "product",
    "product_state_name",
    "product_without_replay",
    "refine_cluster",
    "render",
    "replay",
    "skeleton_picture",
    "split_product_state",
    "subcluster_symbol",
]
