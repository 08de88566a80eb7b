"""Algorithm 2 of the paper: Bayesian optimisation of w from pairwise preferences.

The driver the server (and the oracle experiment) talks to. One iteration:

1. ``D_params ∪= W_new``; mu and UCB of every member of D_params;
2. ``propose()``: N_query pairs (w1 from W_mean, w2 from W_UCB, :mod:`preference.selection`);
3. ``record(w_win, w_lose)`` for each judgement that comes back;
4. ``advance()``: train the utility net N_update steps on all of D_preference, warm-started;
   draw N_sample uniform w; W_new = the N_query with the highest UCB; then step 1 again.

Initially D_params and D_preference are empty and W_new is N_query uniform samples, so
iteration 0's queries pair random parameters (the untrained net's scores order them
arbitrarily). ``best()`` is the member of D_params with the highest mu, leaving out the W_new
that the latest ``advance()`` drew: they join D_params here at once (step 1 of the next
iteration), but in the paper's loop the last W_new never joins before the return, and its
w_best comes "from the collected dataset".

The posterior at each iteration is represented by one fixed set of N_forward weight samples
(a seed drawn when the net changes): mu and UCB over D_params, over the N_sample candidates
and in ``mean_std()`` all come from the same functions, and asking for them again (the
server's dashboard, ``best()``) neither changes them nor consumes randomness, so what the
algorithm proposes next does not depend on who looked at it in between.

Every w in and out is a float64 numpy array of the 7 values in physical units (SPEC §1).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from sim import params as navparams

from .acquisition import score_ucb
from .errors import ConfigError, InvalidPreferenceError, NotReadyError, StateError
from .model import UtilityNet
from .selection import PAIRINGS, make_queries, top_indices
from .validation import check_params

_STATE_VERSION = 1


@dataclass(frozen=True)
class PreferenceConfig:
    """Hyperparameters of Algorithm 2 and the utility net; defaults are the paper's (§7).

    Where the paper is silent the default is ours and says so.
    """

    n_query: int = 10
    """N_query: queries per iteration, and how many new w (W_new) each iteration adds."""
    n_top: int = 10
    """N_top: size of W_mean and W_UCB, the sets the two sides of a query are drawn from."""
    n_update: int = 10_000
    """N_update: Adam steps on all of D_preference per ``advance()``."""
    n_sample: int = 3_500
    """N_sample: uniform candidates scored by UCB to pick W_new."""
    n_forward: int = 50
    """N_forward: weight samples behind each mu and sigma."""
    n_iterations: int = 10
    """Iterations of a study (100 queries); read by drivers, the optimizer never stops."""
    hidden: tuple[int, ...] = (48,)
    """Widths of the hidden Bayesian FC layers (ours; see :mod:`preference.model`)."""
    prior_sigma: float = 1.0
    """Std of the N(0, prior_sigma^2) prior on every weight and bias (ours)."""
    init_sigma: float = 0.05
    """Posterior std at initialisation (ours: small, so early training sees the means)."""
    lr: float = 5e-3
    """Adam step size (ours)."""
    betas: tuple[float, float] = (0.9, 0.999)
    """Adam moment decay rates (the usual defaults)."""
    adam_eps: float = 1e-8
    """Adam denominator guard."""
    pairing: str = "independent"
    """How the N_query queries draw their sides (ours; the paper says only "uniformly"):
    ``"independent"`` per query, or ``"stratified"``, each side dealt from a shuffle of its
    set so that every member of W_mean and W_UCB is shown (:mod:`preference.selection`)."""

    def __post_init__(self):
        for name in ("n_query", "n_top", "n_update", "n_sample", "n_forward", "n_iterations"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
                raise ConfigError(f"{name} must be a non-negative integer, got {value!r}")
        if self.n_query < 2:
            raise ConfigError(f"n_query must be >= 2 (a query needs two distinct w), "
                              f"got {self.n_query}")
        if self.n_top < 1 or self.n_forward < 1:
            raise ConfigError("n_top and n_forward must be >= 1")
        if self.n_sample < self.n_query:
            raise ConfigError(f"n_sample ({self.n_sample}) must be >= n_query ({self.n_query})")
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        object.__setattr__(self, "betas", tuple(float(b) for b in self.betas))
        if not self.hidden or min(self.hidden) < 1:
            raise ConfigError(f"hidden must be one or more positive widths, got {self.hidden}")
        for name in ("prior_sigma", "init_sigma", "lr", "adam_eps"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if self.pairing not in PAIRINGS:
            raise ConfigError(f"pairing must be one of {', '.join(PAIRINGS)}, got {self.pairing!r}")
        if not all(0.0 <= b < 1.0 for b in self.betas) or len(self.betas) != 2:
            raise ConfigError(f"betas must be two numbers in [0, 1), got {self.betas}")

    def to_dict(self) -> dict:
        """Plain-python form (lists for tuples), e.g. for JSON."""
        return {k: list(v) if isinstance(v, tuple) else v
                for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_dict(cls, data: dict) -> "PreferenceConfig":
        """Inverse of :meth:`to_dict`; unknown keys raise :class:`ConfigError`."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - names
        if unknown:
            raise ConfigError(f"unknown PreferenceConfig fields {sorted(unknown)}")
        return cls(**data)


@dataclass
class _Iteration:
    """What one iteration shows: D_params' scores under the current posterior, the queries."""

    mu: np.ndarray
    ucb: np.ndarray
    queries: np.ndarray  # (n_query, 2, 7)


class PreferenceOptimizer:
    """Algorithm 2 with its whole state, resumable at any point.

    Args:
        config: hyperparameters (paper defaults when None).
        seed: seeds every random choice: the initial W_new, the candidates, the query
            draws, the net's initialisation, training noise and posterior samples.
    """

    def __init__(self, config: PreferenceConfig | None = None, seed: int = 0):
        self.config = config if config is not None else PreferenceConfig()
        if not isinstance(self.config, PreferenceConfig):
            raise ConfigError(f"config must be a PreferenceConfig, got {type(config).__name__}")
        self.seed = int(seed)
        rng_seed, net_seed = np.random.SeedSequence(self.seed).spawn(2)
        self._rng = np.random.default_rng(rng_seed)
        self.model = self._make_model(int(net_seed.generate_state(1)[0]))
        self.iteration = 0
        self._d_params = np.empty((0, navparams.DIM))
        self._win: list[np.ndarray] = []
        self._lose: list[np.ndarray] = []
        self.last_loss: float | None = None
        self._new_posterior()
        self._start_iteration(navparams.sample(self._rng, self.config.n_query))

    def _make_model(self, seed: int) -> UtilityNet:
        c = self.config
        return UtilityNet(c.hidden, prior_sigma=c.prior_sigma, init_sigma=c.init_sigma,
                          lr=c.lr, betas=c.betas, adam_eps=c.adam_eps, seed=seed)

    # -- Algorithm 2 ---------------------------------------------------------------------
    def propose(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """This iteration's N_query queries ``(w1, w2)``; the same list until ``advance()``."""
        return [(q[0].copy(), q[1].copy()) for q in self._now.queries]

    def record(self, w_win, w_lose) -> None:
        """Add one judgement ``w_win ≻ w_lose`` (each ``(7,)``) to D_preference.

        Any two distinct valid parameters may be recorded, not only proposed ones.

        Raises:
            InvalidParameterError: a side is malformed or out of bounds.
            InvalidPreferenceError: both sides are the same w.
        """
        win = check_params(w_win, what="w_win", ndim=1)
        lose = check_params(w_lose, what="w_lose", ndim=1)
        if np.array_equal(win, lose):
            raise InvalidPreferenceError("w_win and w_lose are the same parameter")
        self._win.append(win)
        self._lose.append(lose)

    def advance(self) -> None:
        """Train on all of D_preference, pick W_new by UCB, start the next iteration.

        Raises:
            NotReadyError: no preference has been recorded yet.
        """
        if not self._win:
            raise NotReadyError("record at least one preference before advance()")
        c = self.config
        self.last_loss = self.model.fit(np.stack(self._win), np.stack(self._lose), c.n_update)
        self._new_posterior()
        candidates = navparams.sample(self._rng, c.n_sample)
        _, _, ucb = score_ucb(self.model, candidates, c.n_forward, self._posterior_seed)
        self.iteration += 1
        self._start_iteration(candidates[top_indices(ucb, c.n_query)])

    def best(self) -> np.ndarray:
        """The member of :attr:`collected_params` with the highest posterior mean mu, ``(7,)``.

        Algorithm 2 returns the highest-mu w of D_params at the end of its loop, where the
        last W_new has not joined D_params; the paper picks w_best "from the collected
        dataset". So the W_new that the latest :meth:`advance` drew for the next iteration
        are not candidates: no query of theirs has been shown yet.
        """
        n = self._n_collected
        return self._d_params[int(np.argmax(self._now.mu[:n]))].copy()

    def top(self, k: int) -> np.ndarray:
        """The ``k`` members of :attr:`collected_params` with the highest mu, best first, ``(k, 7)``."""
        n = self._n_collected
        return self._d_params[top_indices(self._now.mu[:n], k)].copy()

    def mean_std(self, W) -> tuple[np.ndarray, np.ndarray]:
        """mu and sigma of f at ``W: (n, 7)`` under the current posterior's samples."""
        return self.model.mean_std(W, self.config.n_forward, self._posterior_seed)

    # -- views ---------------------------------------------------------------------------
    @property
    def d_params(self) -> np.ndarray:
        """``(m, 7)`` every w that has been proposed so far (D_params)."""
        return self._d_params.copy()

    @property
    def collected_params(self) -> np.ndarray:
        """D_params without the W_new drawn by the latest :meth:`advance` (all of D_params,
        the initial uniform draw, before the first one). Not every member has been in a query:
        queries come from W_mean and W_UCB only."""
        return self._d_params[:self._n_collected].copy()

    @property
    def collected_mu(self) -> np.ndarray:
        """mu of :attr:`collected_params` under the current posterior (what :meth:`best` ranks)."""
        return self._now.mu[:self._n_collected].copy()

    @property
    def _n_collected(self) -> int:
        # Every advance() appends exactly n_query W_new; before the first one the initial
        # W_new are all there is.
        return len(self._d_params) if self.iteration == 0 else len(self._d_params) - self.config.n_query

    @property
    def preferences(self) -> tuple[np.ndarray, np.ndarray]:
        """D_preference as ``(w_win, w_lose)``, each ``(k, 7)``."""
        empty = np.empty((0, navparams.DIM))
        return (np.stack(self._win) if self._win else empty,
                np.stack(self._lose) if self._lose else empty.copy())

    # -- internals -----------------------------------------------------------------------
    def _new_posterior(self) -> None:
        """Fix the weight samples that stand for the posterior until the net changes."""
        self._posterior_seed = int(self._rng.integers(2**63))

    def _start_iteration(self, w_new: np.ndarray) -> None:
        c = self.config
        self._d_params = np.concatenate([self._d_params, w_new])
        mu, _, ucb = score_ucb(self.model, self._d_params, c.n_forward, self._posterior_seed)
        pairs = make_queries(self._d_params, mu, ucb, n_query=c.n_query, n_top=c.n_top,
                             rng=self._rng, pairing=c.pairing)
        queries = np.stack([self._d_params[list(p)] for p in pairs])
        self._now = _Iteration(mu=mu, ucb=ucb, queries=queries)

    # -- state ---------------------------------------------------------------------------
    def state_dict(self) -> dict:
        """Everything, so a restored optimizer continues exactly as this one would.

        Config, seed, iteration, D_params, D_preference, the current queries and scores,
        the posterior-sample seed, the net (posterior, Adam moments, its torch and numpy
        generator states) and this object's numpy generator state. Only plain Python
        values and numpy arrays: ``torch.save`` (load with ``weights_only=False``) and
        pickle work, and it becomes JSON once the arrays are turned into lists.
        """
        win, lose = self.preferences
        return {
            "version": _STATE_VERSION,
            "config": self.config.to_dict(),
            "seed": self.seed,
            "iteration": self.iteration,
            "rng": self._rng.bit_generator.state,
            "posterior_seed": self._posterior_seed,
            "d_params": self._d_params.copy(),
            "w_win": win,
            "w_lose": lose,
            "mu": self._now.mu.copy(),
            "ucb": self._now.ucb.copy(),
            "queries": self._now.queries.copy(),
            "last_loss": self.last_loss,
            "model": self.model.state_dict(),
        }

    def load_state_dict(self, state: dict) -> None:
        """Become the optimizer that produced ``state`` (its config included).

        Raises:
            StateError: the state is from another version or is incomplete or inconsistent.
        """
        try:
            if state["version"] != _STATE_VERSION:
                raise StateError(f"optimizer state version {state['version']!r}, "
                                 f"this code reads {_STATE_VERSION}")
            config = PreferenceConfig.from_dict(dict(state["config"]))
            d_params = np.asarray(state["d_params"], dtype=np.float64).reshape(-1, navparams.DIM)
            win = np.asarray(state["w_win"], dtype=np.float64).reshape(-1, navparams.DIM)
            lose = np.asarray(state["w_lose"], dtype=np.float64).reshape(-1, navparams.DIM)
            queries = np.asarray(state["queries"], dtype=np.float64)
            mu = np.asarray(state["mu"], dtype=np.float64)
            ucb = np.asarray(state["ucb"], dtype=np.float64)
            if len(d_params) != config.n_query * (int(state["iteration"]) + 1):
                raise StateError(f"optimizer state has {len(d_params)} members of D_params at iteration "
                                 f"{state['iteration']}; every iteration adds n_query = {config.n_query}")
            if (win.shape != lose.shape or mu.shape != (len(d_params),)
                    or ucb.shape != mu.shape or queries.shape != (config.n_query, 2, navparams.DIM)):
                raise StateError("optimizer state arrays do not fit together")
            model = UtilityNet(config.hidden, prior_sigma=config.prior_sigma,
                               init_sigma=config.init_sigma, lr=config.lr, betas=config.betas,
                               adam_eps=config.adam_eps)
            model.load_state_dict(state["model"])
            rng = np.random.default_rng()
            rng.bit_generator.state = state["rng"]
            last_loss = state["last_loss"]
            self.config, self.seed, self.model, self._rng = config, int(state["seed"]), model, rng
            self.iteration = int(state["iteration"])
            self._posterior_seed = int(state["posterior_seed"])
            self._d_params = d_params
            self._win, self._lose = list(win), list(lose)
            self.last_loss = None if last_loss is None else float(last_loss)
            self._now = _Iteration(mu=mu, ucb=ucb, queries=queries)
        except KeyError as exc:
            raise StateError(f"optimizer state lacks {exc}") from None
        except (TypeError, ValueError) as exc:
            if isinstance(exc, StateError):
                raise
            raise StateError(f"optimizer state is malformed: {exc}") from exc

    @classmethod
    def from_state_dict(cls, state: dict) -> "PreferenceOptimizer":
        """A new optimizer restored from :meth:`state_dict` output."""
        try:
            config = PreferenceConfig.from_dict(dict(state["config"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise StateError(f"optimizer state has no usable config: {exc}") from None
        opt = cls(config, seed=0)  # cheap: scores the 10 initial w, nothing more
        opt.load_state_dict(state)
        return opt
