"""Dreamer configuration: frozen dataclasses, validated on construction, with V3 and V2 presets.

DreamerV2 is a configuration of the DreamerV3 code (``version="v2"``), not a second implementation: every place
where the two papers differ is a field here, and :meth:`DreamerConfig.v2` sets those fields to V2's published
values. References:

* V3 -- Hafner, Pasukonis, Ba, Lillicrap (2023), "Mastering Diverse Domains through World Models",
  arXiv:2301.04104 (v1): §2 (world model, eqs. 1-5), §3 (critic / actor learning, eqs. 6-11), App. B (model
  sizes, Table B.1) and the hyper-parameter table (App. W/“Hyperparameters”).
* V2 -- Hafner, Lillicrap, Norouzi, Ba (2021), "Mastering Atari with Discrete World Models", ICLR: §2.1-2.3
  (KL balancing eq. 2, actor loss eq. 6), App. D (hyper-parameters, Atari and DMC columns).

Presets (``size=``): ``"smoke"`` (tiny, a few thousand env steps in seconds), ``"small"`` (this 2-core machine,
one core per run; see :data:`SMALL_TIMING`), ``"paper"`` (the paper's own sizes), and V3's named sizes
``"xs" "s" "m" "l" "xl"`` from Table B.1 (``"xs"`` is the size sheeprl calls ``dreamer_v3_XS``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace

import numpy as np

VERSIONS = ("v3", "v2")
HEADS = ("twohot", "normal")
ACTIVATIONS = ("silu", "elu")
FREE_BITS_MODES = ("step", "mean")
ACTOR_GRADS = ("reinforce", "dynamics")
RETURN_NORMS = ("percentile", "none")
CONTINUES = ("mode", "mean")
CRITIC_LOSSES = ("nll", "huber")
INITIAL_STATES = ("learned", "zeros")


@dataclass(frozen=True)
class ModelSize:
    """Network widths. ``stoch`` categorical latents with ``classes`` classes each (V2 §2.1, V3 §2: 32×32).

    ``deter`` is the GRU state, ``hidden`` the RSSM's internal MLP width, ``units``/``layers`` every other MLP
    (encoder/decoder for vectors, heads, actor, critic), ``cnn_depth`` the first conv layer's channels (doubled at
    each stride-2 stage, V3 App. B "CNN multiplier").
    """

    deter: int
    hidden: int
    stoch: int
    classes: int
    units: int
    layers: int
    cnn_depth: int

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"ModelSize.{f.name} must be a positive int, got {value!r}")


# V3 Table B.1 (GRU units, dense hidden units, CNN multiplier, MLP layers); 32 latents × 32 classes throughout.
V3_SIZES = {
    "xs": ModelSize(deter=256, hidden=256, stoch=32, classes=32, units=256, layers=1, cnn_depth=24),
    "s": ModelSize(deter=512, hidden=512, stoch=32, classes=32, units=512, layers=2, cnn_depth=32),
    "m": ModelSize(deter=1024, hidden=640, stoch=32, classes=32, units=640, layers=3, cnn_depth=48),
    "l": ModelSize(deter=2048, hidden=768, stoch=32, classes=32, units=768, layers=4, cnn_depth=64),
    "xl": ModelSize(deter=4096, hidden=1024, stoch=32, classes=32, units=1024, layers=5, cnn_depth=96),
}
SMOKE_SIZE = ModelSize(deter=32, hidden=32, stoch=4, classes=4, units=32, layers=1, cnn_depth=4)
SMALL_SIZE = ModelSize(deter=128, hidden=128, stoch=8, classes=8, units=128, layers=1, cnn_depth=8)
# V2 App. D: GRU 600 (Atari) / 200 (DMC), 32×32 latents, MLPs of 4 layers × 400 units, CNN depth 48.
V2_ATARI_SIZE = ModelSize(deter=600, hidden=600, stoch=32, classes=32, units=400, layers=4, cnn_depth=48)
V2_DMC_SIZE = ModelSize(deter=200, hidden=200, stoch=32, classes=32, units=400, layers=4, cnn_depth=48)

#: ``smoke``: a few hundred updates must show learning, so its learning rates are 10x the papers' (which are
#: tuned for 1e5-1e6 updates); everything else about the algorithm is the version's own.
SMOKE_SCHEDULE = dict(batch_size=8, seq_len=16, horizon=8, train_ratio=32.0, prefill=200, capacity=20_000,
                      wm_lr=1e-3, actor_lr=3e-4, critic_lr=3e-4)

#: ``small``: the model and train ratio that fit an 800k-step chapter-6 run in under an hour on one core.
SMALL_SCHEDULE = dict(batch_size=16, seq_len=32, horizon=15, train_ratio=8.0, prefill=2_000, capacity=200_000)

#: DreamerV3 ``small``'s two deviations from the paper, on top of :data:`SMALL_SCHEDULE` (issue 33's seeded pilot,
#: data/pilots/dreamer-small/, candidate ``lr10-r32``):
#:
#: - learning rates x10 (world model 1e-3, actor and critic 3e-4; the paper's 1e-4 / 3e-5 / 3e-5): they are tuned
#:   for the 1e5-1e6+ updates of the paper's runs, where a small run makes ~1e4. With the paper's rates at ratio 8
#:   DoorKey-5x5 stayed random for 100k env steps (success 3.7%, policy entropy 1.931 of the uniform 1.95, largest
#:   critic value 0.0) and LavaShortcutMaze-6x6 reached 0.01 after 200k.
#: - train ratio 32, not 8: four times the replayed steps per env step; a small run is sample-starved, not
#:   compute-starved, at 8 (1,453 updates in 100k steps).
#:
#: What the pilot measured at this setting (seed-for-seed the PPO runs' seeds; bar = 95% of PPO's converged return;
#: goal = half of PPO's median env steps to the bar): LavaShortcutMaze-6x6 reached the bar at 15.5k, 13.9k, 21.0k,
#: 19.6k and 23.5k env steps (5 of 5 seeds; goal 20.9k, so 3 of 5 within it), DoorKey-6x6 at 106k, 119k, 150k and
#: 124k (4 of 4; goal 174k over chapter 3's 10 PPO seeds, all within it), at 24-34 CPU-min per 100k env steps under
#: load (DoorKey's median 29); dm_control cartpole balance did NOT reach it in 120k on 2 of 2 seeds (returns 544 and
#: 571 at 100-120k and rising, on PPO's own curve; goal 82k; ~42 CPU-min per 100k). The issue's goal (>= 4 of 5
#: seeds within half of PPO's steps, <= 30 CPU-min per 100k) is met on DoorKey-6x6 and not met on the lava maze
#: (3 of 5) or cartpole (steps and cost): data/pilots/dreamer-small/README.md says why, table.csv counts.
V3_SMALL = dict(wm_lr=1e-3, actor_lr=3e-4, critic_lr=3e-4, train_ratio=32.0)

#: DreamerV2 ``small`` on NovGrid (its Atari column, discrete actions): V2's learning rates x10 and γ = 0.95.
#: Pilot on LavaProof's source task (LavaShortcutMaze-6x6), seed 0, train ratio 8, 200k env steps (~3.1k actor
#: updates; data/pilots/dreamer-lavaproof-source/lr_gamma.py): with V2's Atari rates (2e-4 / 4e-5 / 1e-4) and
#: γ = 0.999 the agent never reaches the goal (nor in the 300k source steps of a full chapter-6 run); rates x3
#: learn to avoid the lava, not to reach the goal; rates x10 reach it in 77% of episodes at 80k-100k steps and
#: collapse to time-outs by 140k; rates x10 with γ = 0.99 converge to the old path's 0.970 by 100k (PPO: ~50k)
#: and stay to 200k; V2's rates with γ = 0.99 never reach the goal. V2's rates are tuned for 1e5-1e6+ updates
#: where a small run makes ~1e4 (smoke's rates are raised for the same reason); γ = 0.999 was set for Atari's
#: dense clipped rewards, while here the only reward ends the episode. DMC small (continuous) keeps V2's DMC
#: column: it was not piloted.
#: γ = 0.99 was not enough either: the first full chapter-6 runs at it collapsed to time-outs after learning the source
#: (LavaProof seed 0 at ~210k steps, recovering, and again at ~520k; seed 1 at ~110k), and the critic was why
#: (data/pilots/dreamer-v2-collapse/diagnose.py, seed 1): its mean value of replayed states rose from 0.29 to
#: 1.2-1.5 -- above the 0.97 any episode can return -- before and through the collapse, the actor then walking
#: into a wall for 360 steps, a never-ending episode the critic valued at ~1.4 and the reward head credited with
#: about +0.007 per step where the reward is 0 (V2's MSE head; ×1/(1-γ) = 100 that alone is worth ~0.7). With
#: γ = 0.95 the same seed converged by 120k and held the old path with the critic's values at or below ~0.98;
#: wm_lr x3 instead of x10 (γ 0.99) still collapsed (at ~180k). A lower γ shortens the horizon over which the
#: critic's and the reward head's errors add up (1/(1-γ) = 20 steps instead of 100), and still prefers the
#: shorter path on these mazes (0.95^12 = 0.54 for LavaProof's 12 steps). V3's two-hot reward and critic with
#: percentile-normalised returns did not need it (γ 0.997, same pilot task, stable through 200k).
#: Not a complete fix: in the first chapter-6 sweep at γ = 0.95 (train ratio 8, not shipped), LavaProof seed 3
#: learnt the source by ~180k and still collapsed at ~250k, turning in place, its critic valuing those states at
#: ~0.84 where they are worth 0; at ratio 4, LavaHurts seed 1 adapted (0.970 by ~150k after the injection), held it
#: for ~320k steps and collapsed to time-outs at ~480k, its critic valuing imagined states at 1.04-1.13 (above any
#: return) through that plateau.
#: Train ratio 4, not the V3 small schedule's 8: at 8 a chapter-6 run took 86 min (LavaProof, 600k steps; ~2 h
#: projected for DoorKeyChange, 800k) on one core of the slower machines this project gets, past the hour a run may
#: take; and on LavaProof's source task (data/pilots/dreamer-v2-train-ratio, 300k steps, γ 0.95) ratio 4 learnt and
#: held the old path on seeds 0, 1 and 3 (by ~220k, ~160k with a dip to 0.75 at 200k, ~100k), where the ratio-8
#: sweep runs of the same seeds did not learn it (seed 0), held it (1) and collapsed (3). Three seeds: a pilot.
V2_SMALL_ATARI = dict(wm_lr=2e-3, actor_lr=4e-4, critic_lr=1e-3, gamma=0.95, train_ratio=4.0)

#: The pilot behind the ``small`` preset (see :meth:`DreamerConfig.v2` / ``v3`` docstrings and bench/dreamer.py).
SMALL_TIMING = (
    "Pilot (otta_lib/bench/dreamer.py) on this 2-core machine while it ran background sweeps (load ~7), one "
    "torch thread, NovGrid DoorKey-6 flat 7x7x3 view, 3 sub-envs: the small model (GRU 128, 8x8 latents, "
    "1x128 MLPs; 0.34M parameters for V2, 0.40M for V3) with batch 16x32 and horizon 15 costs 0.16-0.20 CPU-s "
    "(V2) / 0.23-0.27 CPU-s (V3) per full update (world model + actor + critic; 0.3-0.8 s wall under that "
    "load) and acts at ~2,200-3,000 env steps per CPU-s. Chapter 6's longest run is 800k env steps: acting ~270 s, and at "
    "train ratio 8 it makes 800k x 8 / 512 = 12.5k updates x 0.2 s = ~2,500 s, about 45 min per run on one "
    "core (LavaProof / LavaHurts, 600k steps: ~34 min). An end-to-end pilot of DreamerConfig.v2('small') "
    "on DoorKeyChange-6x6, 3 sub-envs (2k prefill + 10k steps, 156 updates) took 0.209 CPU-s per update "
    "including its acting, projecting 44 CPU-min for 800k steps and 33 for 600k (at load ~10 on 2 cores the "
    "wall time was 3x the CPU time). Train ratio ~11 would fill the hour exactly; 8 leaves headroom. "
    "Whether Dreamer learns at this ratio was piloted afterwards on LavaProof's source task alone "
    "(data/pilots/dreamer-lavaproof-source, seed 0): V2 at ratio 8 (1.5k actor updates in 100k steps) and 32 "
    "(3.6k in 60k) and V3 at 32 never reached the goal, V2 at ratio 256 did after ~5k updates (13k steps) and "
    "collapsed again by 17k. At ratio 8 a LavaProof run makes 4.7k updates before its injection, a DoorKeyChange "
    "run 7.8k; with V2's published rates and γ the small runs did not learn LavaProof's source task, with "
    ":data:`V2_SMALL_ATARI`'s they do (its pilot), and the chapter says so where a run does not."
)


@dataclass(frozen=True)
class DreamerConfig:
    """Every Dreamer hyper-parameter. Build it with :meth:`v3` or :meth:`v2`; the defaults are V3's published
    algorithm and rates at the ``small`` size and schedule (ratio 8), i.e. ``v3("small")`` without
    :data:`V3_SMALL`'s two piloted deviations.

    Loss weights follow V3 eq. 5 (β_pred 1, β_dyn 0.5, β_rep 0.1). For V2, KL balancing with α and scale β
    (V2 eq. 2) is the same code with ``kl_dyn = αβ`` and ``kl_rep = (1-α)β``.
    """

    version: str = "v3"
    size: ModelSize = SMALL_SIZE
    # Replay and training schedule.
    batch_size: int = 16                 # V3: 16 sequences ...
    seq_len: int = 32                    # ... of 64 steps (V3 hyper-parameter table); small: 32
    horizon: int = 15                    # imagination horizon H = 15 (V3 and V2)
    train_ratio: float = 8.0             # replayed steps per env step (V3 §"Replay ratio"; 512 for DMC proprio)
    prefill: int = 2000                  # random env steps before learning starts
    capacity: int = 200_000              # replay steps (V3: 1e6); pixels cost H*W*C bytes each (56x56x3: 9.4 kB)
    # Returns.
    gamma: float = 0.997                 # V3: 1 - 1/333; V2: 0.999 (Atari), 0.99 (DMC)
    lam: float = 0.95                    # λ of the λ-return (both)
    # Optimisation (Adam). V3: wm 1e-4, actor/critic 3e-5, eps 1e-8 / 1e-5, clip 1000 / 100.
    wm_lr: float = 1e-4
    actor_lr: float = 3e-5
    critic_lr: float = 3e-5
    wm_eps: float = 1e-8
    ac_eps: float = 1e-5
    wm_clip: float = 1000.0
    ac_clip: float = 100.0
    weight_decay: float = 0.0            # V2: 1e-6 (AdamW-style decoupled decay)
    # World model.
    activation: str = "silu"             # V3 SiLU; V2 ELU
    norm: bool = True                    # V3 LayerNorm in every MLP/conv; V2 LayerNorm only inside the GRU
    symlog_inputs: bool = True           # V3 §2 "symlog predictions": vector inputs symlog'd, decoder targets too
    unimix: float = 0.01                 # V3: latents and actor are 99% net + 1% uniform; V2: 0
    kl_dyn: float = 0.5                  # V3 β_dyn; V2 αβ
    kl_rep: float = 0.1                  # V3 β_rep; V2 (1-α)β
    free_bits: float = 1.0               # V3: 1 nat; V2: 0 (Atari) / 1 (DMC)
    free_bits_mode: str = "step"         # V3 clips each step's KL; V2 clips the batch mean (its free_avg)
    cont_scale: float = 1.0              # continue-head loss weight; V2 Atari: 5
    head: str = "twohot"                 # reward & critic: V3 two-hot symlog; V2 Normal (MSE)
    bins: int = 255                      # V3: 255 bins, uniformly spaced in symlog space over [-20, 20]
    zero_init_heads: bool = True         # V3: reward and critic output layers start at zero
    cnn_stages: int = 0                  # stride-2 conv stages; 0 = as many (≤ 4) as halve H, W down to ≥ 4
    # V3's reference code starts every sequence (and every episode, at is_first) from a learned h_0 = tanh(w)
    # with z_0 the mode of the prior p(z | h_0); V2's from zeros. With zeros, step 0 of every replayed sequence
    # reads a high loss (1.19 against ~0.72 later in the sequence, V3 small), which would bias any priority.
    initial_state: str = "learned"
    # Imagination's continue flag: V3's reference code uses the continue head's mode (1 if p > 0.5 else 0),
    # V2's its mean (the probability). The mode makes an imagined trajectory's discount exactly γ^t until the
    # model predicts an end, instead of shrinking it by every step's small doubt.
    imagine_continue: str = "mode"
    # Behaviour.
    actor_grad_discrete: str = "reinforce"    # V3 and V2 Atari: REINFORCE ("dynamics": straight-through samples)
    actor_grad_continuous: str = "dynamics"   # V3 and V2 DMC: backprop through the learned dynamics
    entropy_discrete: float = 3e-4       # V3: η = 3e-4 on normalised returns; V2 Atari: 1e-3
    entropy_continuous: float = 3e-4     # V3: 3e-4; V2 DMC: 1e-4
    return_norm: str = "percentile"      # V3 eq. 11: S = EMA(Per95 - Per5), divide by max(1, S); V2: none
    # The critic's loss: the head's NLL of the λ-return (V3's two-hot, V2's Normal) or, for DOPS (thesis eq. 5.2),
    # the Huber loss (δ = 1) of the critic's mean value against it, linear in large TD errors.
    critic_loss: str = "nll"
    retnorm_decay: float = 0.99
    retnorm_limit: float = 1.0
    retnorm_low: float = 0.05
    retnorm_high: float = 0.95
    slow_critic_decay: float = 0.98      # V3: EMA of critic weights, 0.98 per update; V2: 0 (hard copy)
    slow_critic_period: int = 1          # V3: every update; V2: every 100 updates
    slow_critic_reg: float = 1.0         # V3: critic regulariser towards the slow critic's output; V2: 0
    returns_from_slow: bool = False      # V2 computes λ-returns with the target critic; V3 with the critic
    action_min_std: float = 0.1          # continuous actor std range (V3: 0.1..1)
    action_max_std: float = 1.0

    def __post_init__(self):
        def bad(name, allowed):
            raise ValueError(f"DreamerConfig.{name} = {getattr(self, name)!r} is not allowed; {allowed}")

        if self.version not in VERSIONS:
            bad("version", f"choose one of {VERSIONS}")
        if not isinstance(self.size, ModelSize):
            bad("size", "expected a ModelSize (or build with DreamerConfig.v3(size=...))")
        for name, choices in (("head", HEADS), ("activation", ACTIVATIONS), ("free_bits_mode", FREE_BITS_MODES),
                              ("actor_grad_discrete", ACTOR_GRADS), ("actor_grad_continuous", ACTOR_GRADS),
                              ("return_norm", RETURN_NORMS), ("initial_state", INITIAL_STATES),
                              ("imagine_continue", CONTINUES), ("critic_loss", CRITIC_LOSSES)):
            if getattr(self, name) not in choices:
                bad(name, f"choose one of {choices}")
        for name in ("batch_size", "seq_len", "horizon", "capacity", "bins", "slow_critic_period"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                bad(name, "it must be a positive int")
        for name in ("prefill", "cnn_stages"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                bad(name, "it must be a non-negative int")
        if not np.isfinite(self.train_ratio) or self.train_ratio <= 0:
            bad("train_ratio", "it must be > 0 (replayed steps per env step)")
        if self.capacity < self.seq_len:
            bad("capacity", f"it must hold at least one sequence of seq_len = {self.seq_len} steps")
        if self.bins < 2:
            bad("bins", "two-hot needs at least 2 bins")
        for name in ("gamma", "lam", "unimix", "retnorm_decay", "slow_critic_decay", "retnorm_low",
                     "retnorm_high"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                bad(name, "it must be in [0, 1]")
        if self.unimix >= 1.0:
            bad("unimix", "it must be < 1")
        if self.retnorm_low >= self.retnorm_high:
            bad("retnorm_low", f"it must be below retnorm_high = {self.retnorm_high}")
        for name in ("wm_lr", "actor_lr", "critic_lr", "wm_eps", "ac_eps", "wm_clip", "ac_clip"):
            if not getattr(self, name) > 0:
                bad(name, "it must be > 0")
        for name in ("weight_decay", "kl_dyn", "kl_rep", "free_bits", "cont_scale", "entropy_discrete",
                     "entropy_continuous", "slow_critic_reg", "retnorm_limit"):
            if getattr(self, name) < 0:
                bad(name, "it must be >= 0")
        if not 0 < self.action_min_std <= self.action_max_std:
            bad("action_min_std", f"it must be in (0, action_max_std = {self.action_max_std}]")

    # -- presets -------------------------------------------------------------------------------------------
    @classmethod
    def v3(cls, size: str = "small", **overrides) -> "DreamerConfig":
        """DreamerV3 (Hafner et al. 2023) at a size preset; ``overrides`` replace any field.

        ``paper``: size XL of Table B.1 (the paper's default model, 200M parameters), batch 16×64, H = 15,
        train ratio 512 (the paper's DMC-proprio ratio), replay 1e6 steps. ``small`` is sized by the pilot in
        :data:`SMALL_TIMING` and takes :data:`V3_SMALL` (learning rates x10, train ratio 32) from issue 33's
        learning pilot. ``smoke`` is tiny. ``xs``..``xl`` are Table B.1 with the paper's batch 16×64.
        """
        base = {"smoke": dict(size=SMOKE_SIZE, **SMOKE_SCHEDULE),
                "small": dict(size=SMALL_SIZE, **{**SMALL_SCHEDULE, **V3_SMALL}),
                "paper": dict(size=V3_SIZES["xl"], batch_size=16, seq_len=64, horizon=15, train_ratio=512.0,
                              prefill=5_000, capacity=1_000_000)}
        if size in V3_SIZES:
            preset = dict(size=V3_SIZES[size], batch_size=16, seq_len=64, horizon=15, train_ratio=512.0,
                          prefill=5_000, capacity=1_000_000)
        elif size in base:
            preset = base[size]
        else:
            raise ValueError(f"unknown Dreamer size preset {size!r}; choose one of "
                             f"{sorted(base) + sorted(V3_SIZES)}")
        return cls(version="v3", **{**preset, **overrides})

    @classmethod
    def v2(cls, size: str = "small", domain: str = "atari", **overrides) -> "DreamerConfig":
        """DreamerV2 (Hafner et al. 2021) as a configuration of the same code.

        Differences from V3 (V2 §2 and App. D): KL balancing α = 0.8 with scale β (0.1 Atari, 1.0 DMC) and free
        nats on the batch mean (0 Atari, 1 DMC); no symlog; Normal (MSE) reward and value heads; no return
        normalisation, fixed entropy scale (1e-3 Atari REINFORCE, 1e-4 DMC dynamics backprop); a target critic
        copied every 100 updates that also computes the λ-returns; ELU and no LayerNorm outside the GRU; no
        unimix; Adam lr 2e-4 / 4e-5 / 1e-4 (Atari) or 3e-4 / 8e-5 / 8e-5 (DMC), eps 1e-5, clip 100, weight
        decay 1e-6; γ 0.999 (Atari) / 0.99 (DMC); continue loss ×5 (Atari); a zero initial state and the
        continue head's probability (not its mode) in imagination, as V2's code has them. ``paper``: App. D's model sizes and
        batch 16×50; train every 16 (Atari) / 5 (DMC) policy steps is train ratio 50 / 160; replay 2e6 steps.
        ``domain`` picks the Atari (discrete) or DMC (continuous) column; ``small`` and ``smoke`` keep V2's
        algorithm with the sizes of the V3 presets of the same name; Atari ``small`` also takes
        :data:`V2_SMALL_ATARI` (rates x10, γ = 0.95, train ratio 4, from pilots: with the published ones it never
        learnt chapter 6's LavaProof source task, with γ = 0.99 its critic over-valued never-ending episodes until
        it collapsed to time-outs, and ratio 4 keeps a run within about an hour on one core).
        """
        if domain not in ("atari", "dmc"):
            raise ValueError(f"unknown DreamerV2 domain {domain!r}; choose 'atari' or 'dmc'")
        atari = domain == "atari"
        beta, alpha = (0.1, 0.8) if atari else (1.0, 0.8)
        algo = dict(
            version="v2", activation="elu", norm=False, symlog_inputs=False, unimix=0.0,
            kl_dyn=alpha * beta, kl_rep=(1 - alpha) * beta, free_bits=0.0 if atari else 1.0,
            free_bits_mode="mean", cont_scale=5.0 if atari else 1.0, head="normal", zero_init_heads=False,
            entropy_discrete=1e-3, entropy_continuous=1e-4, return_norm="none",
            slow_critic_decay=0.0, slow_critic_period=100, slow_critic_reg=0.0, returns_from_slow=True,
            initial_state="zeros", imagine_continue="mean",
            gamma=0.999 if atari else 0.99, wm_lr=2e-4 if atari else 3e-4, actor_lr=4e-5 if atari else 8e-5,
            critic_lr=1e-4 if atari else 8e-5, wm_eps=1e-5, ac_eps=1e-5, wm_clip=100.0, ac_clip=100.0,
            weight_decay=1e-6,
        )
        sizes = {"smoke": dict(size=SMOKE_SIZE, **SMOKE_SCHEDULE),
                 "small": dict(size=SMALL_SIZE, **{**SMALL_SCHEDULE, **(V2_SMALL_ATARI if atari else {})}),
                 "paper": dict(size=V2_ATARI_SIZE if atari else V2_DMC_SIZE, batch_size=16, seq_len=50,
                               horizon=15, train_ratio=50.0 if atari else 160.0,
                               prefill=50_000 if atari else 1_000, capacity=2_000_000)}
        if size not in sizes:
            raise ValueError(f"unknown DreamerV2 size preset {size!r}; choose one of {sorted(sizes)}")
        return cls(**{**algo, **sizes[size], **overrides})

    def with_(self, **changes) -> "DreamerConfig":
        """A copy with ``changes`` (validated again)."""
        return replace(self, **changes)

    def as_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict) -> "DreamerConfig":
        """Inverse of :meth:`as_dict`; unknown keys are an error naming them."""
        allowed = {f.name for f in fields(cls)}
        unknown = set(values) - allowed
        if unknown:
            raise ValueError(f"unknown Dreamer hyper-parameters {sorted(unknown)}; allowed: {sorted(allowed)}")
        values = dict(values)
        if isinstance(values.get("size"), dict):
            values["size"] = ModelSize(**values["size"])
        return cls(**values)

    def updates_per_env_step(self) -> float:
        """Gradient steps per env step: train ratio / replayed steps per update (batch × sequence length)."""
        return self.train_ratio / (self.batch_size * self.seq_len)


def check_spaces(observation_space, action_space, config: DreamerConfig) -> str:
    """Validate the spaces Dreamer supports; return ``"vector"`` or ``"pixels"``. Errors name what is allowed."""
    import gymnasium as gym

    allowed_obs = "a 1-D Box (vector/symbolic) or an (H, W, C) uint8 Box (pixels)"
    if not isinstance(observation_space, gym.spaces.Box):
        raise ValueError(f"unsupported observation space {observation_space!r}; Dreamer takes {allowed_obs}")
    shape = observation_space.shape
    if len(shape) == 1:
        kind = "vector"
    elif len(shape) == 3 and observation_space.dtype == np.uint8 and shape[-1] in (1, 3, 4):
        kind = "pixels"
        stages = image_stages(shape, config.cnn_stages)
        if stages < 1:
            raise ValueError(f"image observation {shape} cannot be halved even once; H and W must be even")
    else:
        raise ValueError(f"unsupported observation space {observation_space!r} (shape {shape}, dtype "
                         f"{observation_space.dtype}); Dreamer takes {allowed_obs}")
    if isinstance(action_space, gym.spaces.Discrete):
        return kind
    if isinstance(action_space, gym.spaces.Box) and len(action_space.shape) == 1:
        if not (np.allclose(action_space.low, -1) and np.allclose(action_space.high, 1)):
            raise ValueError(f"continuous actions must lie in [-1, 1], got {action_space!r}; rescale the env")
        return kind
    raise ValueError(f"unsupported action space {action_space!r}; Dreamer takes Discrete or a 1-D Box in [-1, 1]")


def image_stages(shape, requested: int) -> int:
    """Stride-2 conv stages for an (H, W, C) image: ``requested``, or (0) the most ≤ 4 that keep H, W ≥ 4 integral."""
    height, width = shape[0], shape[1]
    if requested:
        if height % 2 ** requested or width % 2 ** requested:
            raise ValueError(f"image size {height}x{width} is not divisible by 2**cnn_stages = {2 ** requested}")
        return requested
    stages = 0
    while (stages < 4 and height % 2 ** (stages + 1) == 0 and width % 2 ** (stages + 1) == 0
           and height // 2 ** (stages + 1) >= 4 and width // 2 ** (stages + 1) >= 4):
        stages += 1
    return stages


__all__ = ["DreamerConfig", "ModelSize", "V3_SIZES", "SMALL_TIMING", "check_spaces", "image_stages"]
