"""Constants, goals and the work sizes of every bench section (full and ``--quick``)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from treeik.errors import ConfigurationError
from treeik.solvers.registry import solver_names

TOL_POS = 1e-6  # [m] success tolerance of every static solve
TOL_ROT = 1e-6  # [rad]
DT = 0.01  # [s] control tick of the step benchmarks
SEED_FRAMES = ("E1", "E2", "E3")
# The humanoid rows' frame tasks: pelvis, feet and hands (sites of the bundled humanoid, bodies
# of gymnasium's, which has no hand bodies: its forearms end in the hand geoms).
HUMANOID_FRAMES = ("pelvis", "left_foot", "right_foot", "left_hand", "right_hand")
GYM_FRAMES = ("pelvis", "left_foot", "right_foot", "left_lower_arm", "right_lower_arm")
# Every registered solver, in the registry's order.
STATIC_SOLVERS = tuple(solver_names())
REPORT_DAMPING = 0.01  # the seed report's damping λ, used for poe-damped
JUDGED_BACKEND = "daqp"  # treeik QPSolver's default backend

# Targets of issue 6.
TARGET_STEP_RATIO = 0.5  # treeik QP step time / stock mink.solve_ik time, at most
TARGET_SUCCESS = 0.999  # best solver's success rate on the seed tree, at least
TARGET_MEDIAN_S = 1e-3  # best solver's median static solve time [s], at most
TARGET_PEER_SPEEDUP = 20.0  # IKinSpace time / poe time, at least
# Target of issue 14 item 4.
TARGET_COLLISION_RATIO = 0.5  # treeik QP step / stock mink, self-collision on the humanoid
# Target of issue 17 item 4.
TARGET_COLD_START_S = 0.5  # wall time of `treeik solve` in a new process, every solver [s], at most
# Target of issue 17 item 2: a humanoid row's tick, treeik / stock mink and treeik / pink.
TARGET_HUMANOID_RATIO = 0.25
# Targets of issue 17 item 3: static IK on the humanoid rows and the scaling trees up to
# 60 joints × 8 frames, the best solver's success (at least) and, up to 36 joints, median.
TARGET_ROWS_SUCCESS = 0.999
TARGET_ROWS_MEDIAN_S = 1e-3
TARGET_ROWS_MAX_JOINTS = 60
TARGET_ROWS_MAX_FRAMES = 8
TARGET_ROWS_MEDIAN_MAX_JOINTS = 36


#: The sections of a run, in the order they run (``treeik bench --only`` picks some).
SECTIONS = (
    "step",
    "step_rows",
    "collision",
    "static",
    "static_rows",
    "peers",
    "scaling",
    "cold_start",
    "retarget",
    "humanoids",
    "batch",
)


def check_sections(names: Sequence[str]) -> list[str]:
    """``names`` (``--only``) in run order; ConfigurationError naming any unknown one."""
    unknown = [n for n in names if n not in SECTIONS]
    if not names or unknown:
        raise ConfigurationError(
            f"--only: unknown bench section(s) {', '.join(unknown) or '(none given)'}; "
            f"sections: {', '.join(SECTIONS)}"
        )
    return [n for n in SECTIONS if n in names]


# ---------------------------------------------------------------------- configuration
@dataclass
class BenchConfig:
    """How much work each section does (``quick`` shrinks everything to run in < 1 min)."""

    quick: bool = False
    seed: int = 0
    step_rounds: int = 41  # interleaved rounds of the step benchmark
    step_inner: int = 40  # calls per contestant per round (one sample = their mean)
    n_static: int = 1000  # problems per start kind
    n_static_damped: int = 100  # poe-damped (λ = 0.01) takes ~2,500 updates: first problems only
    n_static_rows: int = 1000  # problems per humanoid static row (issue 17's 1,000)
    n_static_rows_qp: int = 50  # qp on the humanoid static rows (tens of ms a solve): first only
    n_peer: int = 1000  # E3-chain problems per start kind
    scaling_joints: tuple[int, ...] = (6, 12, 24, 36, 48, 60)
    scaling_frames: tuple[int, ...] = (1, 2, 4, 8)
    scaling_frames_joints: int = 60  # joints of the trees of the frame-count sweep
    scaling_joints_frames: int = 3  # frames of the trees of the joint-count sweep
    scaling_rounds: int = 15
    scaling_inner: int = 20
    n_scaling_static: int = 1000  # static problems per generated tree (issue 17's 1,000)
    n_scaling_static_qp: int = 20  # qp's share of them (tens of ms a solve): first only
    # poe's share: on the 60×8 tree it stalls through its 200 restarts (seconds a problem)
    n_scaling_static_poe: int = 100
    profile_calls: int = 300
    cold_start_runs: int = 5  # new processes per solver (after one unmeasured warm-up run each)
    retarget: bool = True  # the retarget section (issue 15) on or off
    retarget_clip_s: float = 10.0  # length of its walking clip [s] (120 Hz)
    retarget_runs: int = 3  # runs of each of its rows (interleaved)
    humanoids: bool = True  # the humanoids section (issue 23) on or off
    humanoids_clip_s: float | None = None  # its hop clip's first seconds; None: all 9.2 s
    humanoids_runs: int = 3  # runs of each of its rows (interleaved; one run a row moved +-25 %)
    humanoids_collision: bool = True  # also each robot with the self-collision limit on
    batch: bool = True  # the batch section (issue 16) on or off
    batch_problems: int = 384  # solve-batch problems per run (seed tree, random starts)
    batch_chunk: int = 32  # problems per task
    batch_clips: int = 8  # retarget clips per run
    # shortest and longest clip [s] (120 Hz), the others log-spaced between: a dataset's spread
    batch_clip_s: tuple[float, float] = (2.5, 20.0)
    batch_runs: int = 3  # runs of each (kind, executor, workers)
    batch_trivial: int = 200  # empty tasks of the round-trip measurement
    batch_executors: tuple[str, ...] = ("pool", "ray")  # quick: the pool only (Ray starts in ~10 s)

    @classmethod
    def make(cls, quick: bool, seed: int = 0) -> BenchConfig:
        if not quick:
            return cls(seed=seed)
        return cls(
            quick=True,
            seed=seed,
            step_rounds=9,
            step_inner=15,
            n_static=100,
            n_static_damped=10,
            n_static_rows=20,
            n_static_rows_qp=5,
            n_peer=40,
            scaling_joints=(6, 24, 60),
            scaling_frames=(1, 8),
            scaling_rounds=5,
            scaling_inner=8,
            n_scaling_static=10,
            n_scaling_static_qp=4,
            n_scaling_static_poe=4,
            profile_calls=60,
            cold_start_runs=3,
            retarget_clip_s=2.0,
            retarget_runs=1,
            humanoids_clip_s=1.0,
            humanoids_runs=1,
            humanoids_collision=False,
            batch_problems=64,
            batch_chunk=16,
            batch_clips=2,
            batch_clip_s=(1.0, 2.0),
            batch_runs=1,
            batch_trivial=50,
            batch_executors=("pool",),
        )


# ---------------------------------------------------------------------- progress units
# Progress-bar units per piece of work, roughly proportional to its time (peer problem = 1).
W_STEP = 3  # one interleaved round of one backend
W_STATIC = 2  # one seed-tree problem through every static solver
W_COLD = 40  # one new `treeik solve` process (about 1 s)


def w_scaling(cfg: BenchConfig) -> int:
    """Units of one generated tree (its step rounds and static problems)."""
    return 20 + W_STATIC * cfg.n_scaling_static
