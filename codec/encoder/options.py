"""The encoder's options, validated once, and what each effort level searches.

:class:`EncodeOptions` holds every choice :func:`vhma.encode` takes besides the input, the output
and the cage; it refuses an invalid one with :class:`InvalidInputError` before any expensive work.
:class:`EffortPolicy` is what an effort level (1 fastest .. 9 most thorough) decides: which
coefficient steps and models are candidates, how the residual model is searched, how many
candidates are coded in full, the zstd levels of the residual model and of the coefficient streams,
and the cage generator's grid and quick-decimation hand-off.

Level 9 is the exhaustive search (every candidate coded at the file's zstd level); levels 1-8
predict candidates' coded sizes from their quantized values' order-0 entropy and code only the
best (:mod:`vhma.encoder.search`). Below level 7 the estimates read fewer points, spread over more
blocks, the cage generator hands a mesh close to the face budget to its topology-safe decimator,
the residual-model searches start warm (the direct coefficients' among the low-rank ones' models, a
second step's among the first's), and (levels 5-6) the second coefficient step is searched only for
the coefficient models that came close to the best at the first. Levels 1-4 try one coefficient step
and code the best estimated residual model of each space on the search's sampled points; level 2 also
codes the near ties, level 3 codes at a higher zstd level, and level 4 codes the two best models of
each space on the sample.
"""

from __future__ import annotations

from dataclasses import dataclass

from vhma.errors import InvalidInputError
from vhma.format.limits import MAX_FRAMES_PER_GROUP
from vhma.sizes import parse_memory

__all__ = ["EncodeOptions", "EffortPolicy", "effort_policy", "DEFAULT_EFFORT", "MAX_EFFORT", "MIN_EFFORT",
           "FORMAT_VERSIONS", "LATEST_FORMAT_VERSION"]

#: the format versions an encoder may be asked to stay within (the oldest that group checks allow
#: first), and the newest, the default
FORMAT_VERSIONS = ("1.3", "1.4", "1.5", "1.6")
LATEST_FORMAT_VERSION = FORMAT_VERSIONS[-1]

MIN_EFFORT, MAX_EFFORT = 1, 9
#: the default level (chosen by ``vhma bench encode``: fast, and close to level 9's sizes)
DEFAULT_EFFORT = 5
#: below level 7: the cage generator's quick-decimation hand-off, as a multiple of the face budget
CAGE_HANDOFF = 1.25
#: levels 1-4: the finer envelope grid tried first in the cage generator's quick mode, by face
#: budget: ``(faces, resolution)`` steps, the last whose ``faces`` the budget reaches applies (these
#: levels keep the grid they were measured with: at level 1 the default level's finer grid for large
#: cages made face-poses' file larger)
CAGE_QUICK_RESOLUTION = ((0, 120),)
#: levels 5-6: the same, finer for large cages (a larger cage follows finer detail of the shape,
#: which a finer grid resolves)
CAGE_QUICK_RESOLUTION_DEFAULT = ((0, 120), (800, 160))
#: below level 7: the points the modelled search reads per frame, in this many contiguous blocks
FAST_SEARCH_POINTS, FAST_SEARCH_BLOCKS = 1024, 32
#: levels 5-6: later coefficient steps searched for the models within this factor of the first's best
#: (on the corpus a model's estimate moved by at most a few percent from one step to the next where
#: the later step won, so a model further behind than this does not catch up)
STEP_PRUNE = 1.05
#: levels 5-6: the coefficient streams (frame groups, coefficient basis) of a sequence of at most this
#: many coordinates (frames x points x 3) are coded at the options' zstd level, above the policy's
#: cap (their layouts weighed at the cap): the slowest levels code sparse residuals markedly smaller,
#: at a cost that grows with the coordinates, so a larger sequence (a million-point shape's) stays
#: at the cap; the residual model stays at the cap too: it gains little there and costs most
FULL_LEVEL_VALUES = 1 << 23
#: levels 5-8: residual models per space coded on the search's sampled points (the best estimated)
SAMPLED_FINALISTS = 3
#: levels 1-4: the largest residual-model rank (long sequences at tight bounds need high ranks) and
#: the frame groups the estimates read (four groups of a long sequence whose motion changes over time
#: can miss where a model at a coarse step leaves large residuals, and the estimate then prefers it)
LOW_LEVEL_RESIDUAL_MODEL_RANK, LOW_LEVEL_SEARCH_GROUPS = 128, 8
#: levels 2-8: candidates whose estimated size is within this fraction of the best's are coded too
#: (near ties the estimate cannot order), at most MAX_CLOSE_CANDIDATES in all
CLOSE_ESTIMATE, MAX_CLOSE_CANDIDATES = 0.10, 3


@dataclass(frozen=True)
class EffortPolicy:
    """What one effort level searches."""

    effort: int
    #: coefficient steps tried, as fractions of the error bound
    step_ratios: tuple[float, ...]
    #: coefficient models considered under ``coefficient_model="auto"``
    models: tuple[str, ...]
    #: residual-model search: "exhaustive" (every candidate coded) or "modelled" (sizes estimated)
    residual_model_search: str
    #: largest residual-model rank a modelled search considers
    max_residual_model_rank: int
    #: candidates (coefficient model with its residual model) coded in full after the estimate
    coded_candidates: int
    #: basis-step fractions a modelled search refines over at the chosen rank (a prefix of the list)
    step_fractions: int
    #: largest zstd level of the residual model and of the coefficient streams (frame groups,
    #: coefficient basis) (None: the options' level)
    max_zstd_level: int | None
    #: the analysis' least-squares solver: "svd" (one SVD of the basis matrix) or "gram" (Cholesky of
    #: the regularised normal equations of the column-scaled basis: the same filter, cheaper)
    analysis: str
    #: the cage generator's envelope grid: None (its default) or the largest resolution used
    cage_resolution: int | None
    #: faces the cage generator's quick decimation hands to its topology-safe decimator, as a
    #: multiple of the face budget: None (its default, several times the budget) or a smaller one
    cage_handoff: float | None = None
    #: with ``cage_handoff``: a finer envelope grid tried first in the generator's quick mode (one
    #: attempt, refused where its quick decimation is not clean), before ``cage_resolution``, as
    #: ``(faces, resolution)`` steps by face budget (see :meth:`quick_cage_resolution`)
    cage_quick_resolution: tuple[tuple[int, int], ...] = ()
    #: a modelled search quantizes and searches the later coefficient steps only for the coefficient
    #: models whose estimate at the first step came within this factor of the best (None: all)
    step_prune: float | None = None
    #: most points, and their contiguous blocks, a modelled search's estimates read per frame
    search_points: int = 4096
    search_blocks: int = 4
    #: frame groups a modelled search's estimates read, evenly spread (at least 2)
    search_groups: int = 4
    #: warm starts: the direct coefficients' residual models searched among the low-rank ones', and a
    #: later step's among the first step's of the same coefficient model (not every rank and step)
    warm_start: bool = False
    #: a modelled search also codes in full the next candidates (up to :data:`MAX_CLOSE_CANDIDATES` in
    #: all) whose estimate comes within this fraction of the best's: the estimate cannot tell such
    #: candidates apart (None: only ``coded_candidates``)
    close_estimate: float | None = None
    #: residual models per space a modelled search codes on its sampled points, the best estimated
    #: first (the estimate only ranks them; 0: the estimate decides)
    sampled_finalists: int = 0
    #: a modelled search picks the rank at each of this many first step fractions (rank and step
    #: interact: a finer step can favour a lower rank), then the other fractions at the best rank
    rank_search_fractions: int = 1
    #: the coefficient streams of a sequence of at most this many coordinates are coded at the
    #: options' zstd level, beyond ``max_zstd_level`` (0: never)
    full_level_values: int = 0

    @property
    def exhaustive(self) -> bool:
        return self.residual_model_search == "exhaustive"

    def quick_cage_resolution(self, max_faces: int) -> int | None:
        """The quick mode's first envelope grid for a cage of ``max_faces`` faces (None: no quick grid)."""
        chosen = None
        for faces, resolution in self.cage_quick_resolution:
            if max_faces >= faces:
                chosen = resolution
        return chosen


def effort_policy(effort: int) -> EffortPolicy:
    """The :class:`EffortPolicy` of ``effort`` (1..9)."""
    if effort >= 9:  # today's search: every candidate coded
        return EffortPolicy(9, (0.25, 0.5), ("direct", "low-rank", "rest"), "exhaustive", 384, 0, 7, None,
                            "svd", None)
    if effort >= 7:
        return EffortPolicy(effort, (0.25, 0.5), ("direct", "low-rank", "rest"), "modelled", 192, 2, 7, None,
                            "gram", None, close_estimate=CLOSE_ESTIMATE, sampled_finalists=SAMPLED_FINALISTS)
    fast = {"cage_handoff": CAGE_HANDOFF, "cage_quick_resolution": CAGE_QUICK_RESOLUTION,
            "search_points": FAST_SEARCH_POINTS, "search_blocks": FAST_SEARCH_BLOCKS, "warm_start": True}
    if effort >= 5:
        return EffortPolicy(effort, (0.25, 0.5), ("direct", "low-rank", "rest"), "modelled", 192, 1, 4, 9,
                            "gram", 60, step_prune=STEP_PRUNE, close_estimate=CLOSE_ESTIMATE,
                            sampled_finalists=SAMPLED_FINALISTS, rank_search_fractions=2,
                            full_level_values=FULL_LEVEL_VALUES,
                            **(fast | {"cage_quick_resolution": CAGE_QUICK_RESOLUTION_DEFAULT}))
    # levels 1-4: one coefficient step; each level adds one thing to the level below it
    low = fast | {"sampled_finalists": 1, "search_groups": LOW_LEVEL_SEARCH_GROUPS}
    if effort >= 2:  # near ties coded too
        low |= {"close_estimate": CLOSE_ESTIMATE}
    if effort >= 4:  # the two best residual models of each space coded on the sample
        low |= {"sampled_finalists": 2}
    zstd_cap = 6 if effort >= 3 else 3  # level 3: the streams coded at a higher zstd level
    return EffortPolicy(effort, (0.25,), ("direct", "low-rank", "rest"), "modelled", LOW_LEVEL_RESIDUAL_MODEL_RANK,
                        1, 2, zstd_cap, "gram", 60, **low)


#: the coefficient models a caller may ask for: ``auto`` (the smallest file of the effort level's
#: candidates), ``direct`` and ``low-rank`` (the motion in the harmonic coefficients), ``rest`` (no
#: harmonic motion: the rest pose's coefficients in every frame, every motion in the residual model)
COEFFICIENT_MODELS = ("auto", "direct", "low-rank", "rest")


@dataclass(frozen=True)
class EncodeOptions:
    """Every encoder option besides the input, output and cage, validated on construction.

    The fields mirror :func:`vhma.encode`'s keyword arguments (see there).
    """

    max_error: object = "0.02%"
    cage_faces: int | None = None
    residuals: bool = True
    frames_per_group: int = 32
    external_reference: bool = False
    reference_bits: int | None = None
    reference_coding: str = "auto"
    coefficient_step: float | None = None
    regularization: float = 1e-3
    coefficient_model: str = "auto"
    residual_lattice: str = "bcc"
    residual_model: str | int = "auto"
    vertex_order: str = "input"
    cage_coding: str = "auto"
    level: int = 19
    effort: int = DEFAULT_EFFORT
    backend: str | None = None
    #: memory budget in bytes or as ``"4G"`` (None: :func:`vhma.sizes.default_memory_budget`); a
    #: sequence whose in-memory encoding would need more is encoded by :mod:`vhma.encoder.bounded`
    memory: int | str | None = None
    #: True: always the bounded encoder; False: never; None: by the budget
    bounded: bool | None = None
    #: format 1.4 level order: every group's coefficients, then the residual model, then every group's
    #: residuals, so that the file's prefix up to a level's end decodes that level (streaming by level)
    progressive: bool = False
    #: the newest format version the file may use ("1.3" .. "1.6"): for decoders of an older version
    #: (1.5: no harmonic weights of the residual model; 1.4: no geometric prediction either; 1.3: no
    #: level order either)
    format_version: str = LATEST_FORMAT_VERSION

    def __post_init__(self) -> None:
        if self.memory is not None:
            parse_memory(self.memory)  # refuses what is not a positive size
        if self.bounded not in (None, True, False):
            raise InvalidInputError(f"bounded must be True, False or None, got {self.bounded!r}")
        if isinstance(self.effort, bool) or not isinstance(self.effort, int) or not (
                MIN_EFFORT <= self.effort <= MAX_EFFORT):
            raise InvalidInputError(f"effort must be an integer in {MIN_EFFORT}..{MAX_EFFORT}, got {self.effort!r}")
        if isinstance(self.level, bool) or not isinstance(self.level, int) or not 1 <= self.level <= 22:
            raise InvalidInputError(f"zstd level must be an integer in 1..22, got {self.level!r}")
        if not 1 <= int(self.frames_per_group) <= MAX_FRAMES_PER_GROUP:
            raise InvalidInputError(
                f"frames per group must be in 1..{MAX_FRAMES_PER_GROUP}, got {self.frames_per_group}")
        if self.cage_coding not in ("auto", "exact"):
            raise InvalidInputError(f"unknown cage coding '{self.cage_coding}' (auto or exact)")
        if self.coefficient_model not in COEFFICIENT_MODELS:
            raise InvalidInputError(
                f"unknown coefficient model '{self.coefficient_model}' ({', '.join(COEFFICIENT_MODELS)})")
        if self.coefficient_model == "rest" and (not self.residuals or self.residual_model == "none"):
            raise InvalidInputError("the rest-pose coefficient model keeps every motion in the residual model: "
                                    "it needs residuals and a residual model")
        if self.residual_lattice not in ("bcc", "cube"):
            raise InvalidInputError(f"unknown residual lattice '{self.residual_lattice}' (bcc or cube)")
        if self.vertex_order not in ("input", "coder"):
            raise InvalidInputError(f"unknown vertex order '{self.vertex_order}' (input or coder)")
        if self.format_version not in FORMAT_VERSIONS:
            raise InvalidInputError(f"unknown format version {self.format_version!r} "
                                    f"({', '.join(FORMAT_VERSIONS)})")
        if self.progressive and self.format_minor < 4:
            raise InvalidInputError("a progressive (level-ordered) file needs format 1.4 or later")
        rm = self.residual_model
        if isinstance(rm, bool) or not (rm in ("auto", "none") or (isinstance(rm, int) and 0 <= rm <= 1024)):
            raise InvalidInputError(f"unknown residual model {rm!r} (auto, none or a rank 0..1024)")

    @property
    def format_minor(self) -> int:
        """The minor version of :attr:`format_version`."""
        return int(self.format_version.split(".")[1])

    @property
    def policy(self) -> EffortPolicy:
        return effort_policy(self.effort)

    @property
    def residual_model_choice(self) -> bool | int:
        """True: search the residual model; False: none; an integer: that rank."""
        rm = self.residual_model
        return rm != "none" and (rm if isinstance(rm, int) else True)

    @property
    def zstd_level(self) -> int:
        """The zstd level of the residual model at this effort."""
        cap = self.policy.max_zstd_level
        return self.level if cap is None else min(self.level, cap)

    def group_zstd_level(self, n_values: int) -> int:
        """The zstd level of the coefficient streams (frame groups, coefficient basis) of a sequence of
        ``n_values`` coordinates."""
        return self.level if n_values <= self.policy.full_level_values else self.zstd_level
