"""Every tunable of Algorithm 1 (SAC + GRU, randomised w) in one place."""
from __future__ import annotations

from dataclasses import asdict, dataclass, field


@dataclass
class NetConfig:
    """Layer sizes of actor and critic (Fig. 2 left; the paper gives none)."""

    obs_hidden: int = 64  #: observation branch width
    w_hidden: int = 32  #: navigation-parameter branch width
    action_hidden: int = 32  #: critic's action branch width
    merge_hidden: int = 64  #: FC after concatenating the branches
    gru_hidden: int = 64  #: GRU state size (64: the update is matmul-bound on 2 CPU cores)
    head_hidden: int = 128  #: FC after the GRU
    critic_hidden: int = 128  #: width of the two layers of the privileged (feed-forward) critic


#: Ranges of the settable numbers (``--set``): counts and sizes are at least 1 (0 divided by zero
#: or trained on NaN losses), rates and weights above 0, the few that may be 0 listed here.
_RANGES = {"warmup_steps": (0, float("inf")), "burn_in": (0, float("inf")), "min_alpha": (0, float("inf")),
           "gamma": (0, 1), "tau": (0, 1), "actor_average": (0, 0.999999), "target_entropy": (-float("inf"), float("inf")),
           "parallel_collection": (0, 1), "keep_snapshots": (0, 1),
           "privileged_critic": (0, 1), "relabel_share": (0, 1), "corner_share": (0, 1), "corner_jitter": (0, 0.5),
           "small_crowds": (0, 16)}
#: Keys whose lower end is excluded (a rate of exactly 0 learns nothing).
_OPEN_LOW = {"gamma", "tau", "lr_actor", "lr_critic", "lr_alpha", "init_alpha", "updates_per_step", "grad_clip",
             "checkpoint_minutes"}


def _bounds(key: str) -> tuple[float, float]:
    if key in _RANGES:
        return _RANGES[key]
    return (0, float("inf")) if key in _OPEN_LOW else (1, float("inf"))


@dataclass
class TrainConfig:
    """SAC with recurrent replay on the batched simulator (SPEC §5)."""

    seed: int = 0
    n_envs: int = 16  #: environments stepped together (E)
    n_agents: int = 10  #: agents per environment (N, the paper's 10)
    episode_steps: int = 1000  #: T: episodes truncate here
    n_mazes: int = 32  #: procedural mazes in the training pool
    n_rooms: int = 32  #: procedural furnished rooms in the pool (cafe-like, never the cafe)
    layout_growth: float = 1.0  #: 1-2: raises the upper ends of the maze and room sizes by this (sim.layout; the largest area by its square), so that 10 agents are sometimes sparse: at 1 another agent was nearly always near and the policy learned "heavy w_social -> stop" as a prior
    fixed_params: str | None = None  #: baseline name: train a fixed-w policy (Table III comparison)

    gamma: float = 0.99
    tau: float = 0.005  #: target network Polyak factor
    lr_actor: float = 1e-4  #: below the critic's: a 3e-4 actor ran ahead of its critic and degraded after ~10k updates
    lr_critic: float = 3e-4
    lr_alpha: float = 3e-4
    init_alpha: float = 0.1
    min_alpha: float = 0.01  #: entropy-weight floor: without it alpha fell to 0.002, entropy collapsed and stops tripled
    target_entropy: float = -2.0  #: -|A|
    batch_sequences: int = 64  #: sequences per update (64: 1.66x the samples per second of update time of 32)
    burn_in: int = 8  #: steps replayed only to warm the GRU state
    train_len: int = 16  #: steps per sequence that carry loss
    replay_steps: int = 8000  #: time steps kept per agent stream (x E*N streams)
    warmup_steps: int = 150  #: env steps with uniform random actions before learning
    updates_per_step: float = 0.5  #: gradient updates per batched env step (E*N transitions)
    grad_clip: float = 10.0
    actor_average: float = 0.999  #: Polyak factor of the averaged actor that snapshots also keep (0: none)
    torch_threads: int = 1  #: 1: the collector steps the environments on the other core; OpenMP spin-waits when oversubscribed
    parallel_collection: bool = True  #: step the environments in a second process while this one updates (policies.collector); False: in turn, in this process; the same run bit for bit over the same rounds (a --minutes budget fits more rounds in with the process)
    collect_steps: int = 20  #: env steps per collection round: the acting actor lags the learner by at most collect_steps * updates_per_step updates

    # Issue 29's levers; each was measured on/off at equal budget (policies/checkpoints/ablation/).
    privileged_critic: bool = True  #: asymmetric actor-critic: the critics are feed-forward over sim.privileged's state (true neighbours, true scan), the actor keeps SPEC §3's observation
    relabel_share: float = 0.5  #: share of sampled sequences whose reward part of w (w_stop, w_socialLimit, w_social) is redrawn and their rewards rebuilt (the motion part changes the dynamics: never relabelled)
    corner_share: float = 0.3  #: share of agents whose motion numbers are drawn near Table II's min/mid/max (departs from SPEC §1's uniform p_W: uniform puts ~0.05 % of episodes near the all-min corner that 7 Table III cells use)
    corner_jitter: float = 0.05  #: uniform jitter of a corner draw, as a share of the Table I range
    small_crowds: int = 2  #: extra single environments with fewer agents (1 up to 0.7 n_agents: 1 and 7), so that an empty room happens; each costs the collector about 1 ms a step

    checkpoint_minutes: float = 1.5  #: often: the best policy can come early (selection picks among snapshots)
    keep_snapshots: bool = True  #: also keep every checkpoint's policy under snapshots/ (for `prefnav select`)
    log_every_updates: int = 200
    net: NetConfig = field(default_factory=NetConfig)

    def to_dict(self) -> dict:
        return asdict(self)

    def with_overrides(self, items: list[str]) -> "TrainConfig":
        """This config with ``KEY=VALUE`` overrides of its numeric and boolean fields applied
        (``net.KEY`` for a layer size), each value read as that field's type; ``seed``,
        ``n_envs`` and ``layout_growth`` are left to their own CLI options.

        Raises:
            ValueError: an unknown or non-overridable key, a malformed item, or a value that is
                not of the field's type (the message names the item).
        """
        d = self.to_dict()
        own_option = {"seed", "n_envs", "layout_growth"}  # `prefnav train` has checked options for these
        for item in items:
            key, sep, text = item.partition("=")
            key, text = key.strip(), text.strip()
            if not sep or not key or not text:
                raise ValueError(f"{item!r} is not KEY=VALUE")
            *parent, name = key.split(".")
            if parent not in ([], ["net"]):
                raise ValueError(f"unknown config key {key!r}")
            table = d["net"] if parent else d
            if not parent and name in own_option:
                flag = {"seed": "--seed", "n_envs": "--envs", "layout_growth": "--layout-growth"}[name]
                raise ValueError(f"{key} is set with {flag}, not --set")
            if name not in table or isinstance(table[name], (dict, str)) or table[name] is None:
                settable = [k for k, v in d.items() if isinstance(v, (int, float)) and k not in own_option]
                settable += [f"net.{k}" for k in d["net"]]
                raise ValueError(f"unknown config key {key!r}; numeric and boolean keys: {', '.join(settable)}")
            kind = type(table[name])
            try:
                if kind is bool:
                    if text.lower() not in ("true", "false", "1", "0"):
                        raise ValueError
                    value = text.lower() in ("true", "1")
                else:
                    value = kind(text)
                    if kind is float and value != value:
                        raise ValueError
            except ValueError:
                raise ValueError(f"{key}: {text!r} is not a valid {kind.__name__}") from None
            low, high = _bounds(key)
            if not (low < value if key in _OPEN_LOW else low <= value) or value > high:
                rng = f"{'>' if key in _OPEN_LOW else '>='} {low}" + (f" and <= {high}" if high != float("inf") else "")
                raise ValueError(f"{key}: {text!r} is out of range (must be {rng})")
            table[name] = value
        return TrainConfig.from_dict(d)

    #: What a config saved before issue 29's levers existed ran with (its run resumes as it was).
    _BEFORE_LEVERS = {"privileged_critic": False, "relabel_share": 0.0, "corner_share": 0.0, "small_crowds": 0,
                      "batch_sequences": 32}

    @classmethod
    def from_dict(cls, d: dict) -> "TrainConfig":
        d = dict(d)
        if "privileged_critic" not in d:
            d = {**cls._BEFORE_LEVERS, **d}
        net = NetConfig(**d.pop("net", {}))
        return cls(net=net, **d)
