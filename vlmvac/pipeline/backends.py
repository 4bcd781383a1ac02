"""What a run is built from, by name: one `Registry` per kind of backend, and `Backends`.

Each registry maps a name to what builds that backend from a `RunConfig`; its keys are the only
valid names (`check` holds a config's fields to them). A new backend is one class and one line:
here for a teacher, grounder, replay strategy or image features, e.g.
`TEACHERS.register("mine", lambda cfg, api_key=None: MyTeacher())` (grounder factories also get
the teacher's key and throttle: `cfg, api_key=None, throttle=None`); beside its kind for those
the library also looks up by name itself: `STUDENTS` (vlmvac.student), `EMBEDDERS`
(vlmvac.embed), `SOURCES` (vlmvac.sources).

A backend answers for itself through its class, never through its name: a factory wrapped in
`builds(cls)` lets the class speak before one is built: a teacher's `default_grounder` (the
grounder it pairs with when none is named) and `audit_share` (the share of confident frames
asked only to score the student), a backend's `needs_truth` (it answers from the synthetic
world's ground truth, so only on world frames), `needs_key` (it calls the OpenAI-compatible
endpoint, with the teacher's key) and `local_problem` (files it needs, such as weights, missing
here); a student's `config_problem` and `local_problem`; a source's `has_truth`.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field, fields, replace
from typing import TYPE_CHECKING, Any

from vlmvac.config import ConfigError, RunConfig
from vlmvac.embed import EMBEDDERS, make_embedder
from vlmvac.embed.image import ColourTextureFeatures, StudentFeatures
from vlmvac.pool import Pool
from vlmvac.registry import Registry, builds
from vlmvac.replay import (
    RARE_DAYS,
    BalancedReplay,
    ClusterReplay,
    CumulativeLearning,
    NaiveFineTuning,
    RandomReplay,
)
from vlmvac.replay.trust import Agreement, CleanlabCheck, LabelCheck, TrustAll
from vlmvac.sources import SOURCES, make_source
from vlmvac.sources.world import WORLDS
from vlmvac.student import STUDENTS
from vlmvac.teacher import (
    DEFAULT_MODEL,
    CachedTeacher,
    OpenAIVLM,
    OwlViTGrounder,
    ReplyCache,
    SimulatedGrounder,
    SimulatedVLM,
    Throttle,
    VLMGrounder,
    throttled,
)

if TYPE_CHECKING:
    from vlmvac.embed import Embedder
    from vlmvac.embed.image import ImageFeatures
    from vlmvac.replay import Strategy
    from vlmvac.sources import FrameSource
    from vlmvac.student.base import Student
    from vlmvac.teacher import Grounder, Teacher


def _openai_vlm(cfg: RunConfig, api_key: str | None = None) -> OpenAIVLM:
    """The run's OpenAI-compatible client: --teacher-model at --teacher-base-url, with the key."""
    key = {"api_key": api_key} if api_key else {}
    return OpenAIVLM(
        cfg.endpoint.model, cfg.endpoint.base_url, timeout_s=cfg.endpoint.timeout_s, **key
    )


@builds(OpenAIVLM)
def _openai_teacher(cfg: RunConfig, api_key: str | None = None) -> Teacher:
    """GPT-4o or any OpenAI-compatible VLM, behind the reply cache under the storage root."""
    return CachedTeacher(_openai_vlm(cfg, api_key), ReplyCache(cfg.storage / "teacher_cache"))


@builds(VLMGrounder)
def _vlm_grounder(
    cfg: RunConfig, api_key: str | None = None, throttle: Throttle | None = None
) -> Grounder:
    """The teacher's own model asked for boxes: same endpoint, key, timeout, throttle, cache;
    its answers read in `grounder_box_format`."""
    vlm = _openai_vlm(cfg, api_key)
    cache = ReplyCache(cfg.storage / "teacher_cache")
    run = f"{cfg.storage}|{cfg.run_id}"  # the ambiguity warning, once per run
    return VLMGrounder(vlm, cache, throttle, box_format=cfg.grounding.box_format, run=run)


@builds(OwlViTGrounder)
def _owl_grounder(cfg: RunConfig, **_: Any) -> Grounder:
    """OWL-ViT or OWLv2 (the weights say which) from `grounder_model`, a local path."""
    return OwlViTGrounder(model_path=cfg.grounding.model or DEFAULT_MODEL)


def _sim_profile(cfg: RunConfig) -> tuple[str, float]:
    """The simulated teacher's error model: (profile, error scale)."""
    return cfg.simulated.profile, cfg.simulated.error_scale


TEACHERS: Registry[Callable[..., Teacher]] = Registry(
    "teacher",
    simulated=builds(SimulatedVLM)(
        lambda cfg, api_key=None: SimulatedVLM(
            cfg.seed, cfg.simulated.error_rate, cfg.world, *_sim_profile(cfg)
        )
    ),
    openai=_openai_teacher,
)
GROUNDERS: Registry[Callable[..., Grounder]] = Registry(
    "grounder",
    simulated=builds(SimulatedGrounder)(
        lambda cfg, **_: SimulatedGrounder(cfg.seed, 0.05, *_sim_profile(cfg))
    ),
    owlvit=_owl_grounder,
    owlv2=_owl_grounder,
    vlm=_vlm_grounder,
)
LABEL_CHECKS: Registry[Callable[[RunConfig], LabelCheck]] = Registry(
    "label_check",
    none=lambda cfg: TrustAll(),
    agreement=lambda cfg: Agreement(cfg.label_check_conf),
    cleanlab=lambda cfg: CleanlabCheck(),
)
STRATEGIES: Registry[Callable[[RunConfig], Strategy]] = Registry(
    "method",
    replay=lambda cfg: ClusterReplay(cfg.buffer_size, cfg.n_clusters),
    naive=lambda cfg: NaiveFineTuning(),
    cumulative=lambda cfg: CumulativeLearning(),
    random=lambda cfg: RandomReplay(cfg.buffer_size),
    balanced=lambda cfg: BalancedReplay(cfg.buffer_size),
    **{
        "vision-replay": lambda cfg: ClusterReplay(
            cfg.buffer_size, cfg.n_clusters, name="vision-replay", features="image"
        ),
        # candidates for a replay that beats random (docs/results.md, the study's design)
        "replay-sqrt": lambda cfg: ClusterReplay(
            cfg.buffer_size, cfg.n_clusters, name="replay-sqrt", allocation="sqrt"
        ),
        "replay-strata": lambda cfg: ClusterReplay(
            cfg.buffer_size,
            cfg.n_clusters,
            name="replay-strata",
            allocation="proportional",
            floor=5,
        ),
        "replay-rainbow": lambda cfg: ClusterReplay(
            cfg.buffer_size, cfg.n_clusters, name="replay-rainbow", within="uncertainty"
        ),
        "replay-reservoir": lambda cfg: ClusterReplay(
            cfg.buffer_size, cfg.n_clusters, name="replay-reservoir", within="reservoir"
        ),
        "replay-auto": lambda cfg: ClusterReplay(
            cfg.buffer_size, name="replay-auto", auto_clusters=True
        ),
        "replay-rare": lambda cfg: ClusterReplay(
            cfg.buffer_size,
            cfg.n_clusters,
            name="replay-rare",
            allocation="proportional",
            rare_days=RARE_DAYS,
        ),
    },
)
# What vision-replay clusters, from the config and the student that gated the day.
IMAGE_FEATURES: Registry[Callable[[RunConfig, Any], ImageFeatures]] = Registry(
    "image_features",
    colour=lambda cfg, student: ColourTextureFeatures(),
    student=lambda cfg, student: StudentFeatures(student),
)
# The RunConfig field each registry checks (`source` is a spec: `make_source` checks it).
REGISTRIES: dict[str, Registry[Any]] = {
    "method": STRATEGIES,
    "teacher": TEACHERS,
    "grounder": GROUNDERS,
    "embedder": EMBEDDERS,
    "image_features": IMAGE_FEATURES,
    "student": STUDENTS,
    "label_check": LABEL_CHECKS,
    "world": WORLDS,
}


def default_grounder(teacher: str) -> str:
    """The grounder `teacher` pairs with when none is named (simulated when it names none)."""
    return TEACHERS.trait(teacher, "default_grounder", "simulated")


def report_traits(cfg: RunConfig) -> dict:
    """What the run's backends say of themselves that a report needs, stored with its config:
    whether the teacher's error profile shapes its answers (Table I then names the profile)."""
    return {"teacher_has_profile": bool(TEACHERS.trait(cfg.teacher, "has_profile", False))}


def audit_share(cfg: RunConfig) -> float:
    """The share of confident frames also asked, to score the student (see `audit_fraction`):
    the config's, else the teacher's own (all for a free one, 5% for a paid one)."""
    if cfg.audit_fraction is not None:
        return cfg.audit_fraction
    return TEACHERS.trait(cfg.teacher, "audit_share", 0.05)


def has_truth(cfg: RunConfig) -> bool:
    """Whether the run's frames carry ground truth (the synthetic world's)."""
    return SOURCES.trait(cfg.source.partition(":")[0], "has_truth", False)


def _with(cfg: RunConfig, attr: str) -> list[str]:
    """The fields of `cfg` naming a teacher or grounder whose class has `attr` set."""
    grounder = cfg.grounder or default_grounder(cfg.teacher)  # checked or not
    named = (("teacher", TEACHERS, cfg.teacher), ("grounder", GROUNDERS, grounder))
    return [f for f, reg, name in named if reg.trait(name, attr, False)]


def truth_only(cfg: RunConfig) -> list[str]:
    """The fields of `cfg` naming a backend that answers only from the world's ground truth."""
    return _with(cfg, "needs_truth")


def key_users(cfg: RunConfig) -> list[str]:
    """The fields of `cfg` naming a backend that calls the OpenAI-compatible endpoint."""
    return _with(cfg, "needs_key")


def local_problems(cfg: RunConfig) -> list[tuple[str, str]]:
    """(field, why) for each backend of `cfg` that this machine cannot run: weights not here, a
    device torch does not see."""
    grounder = cfg.grounder or default_grounder(cfg.teacher)
    named = ((TEACHERS, cfg.teacher), (GROUNDERS, grounder), (STUDENTS, cfg.student))
    checks = [reg.trait(name, "local_problem") for reg, name in named]
    return [p for p in (check(cfg) for check in checks if check) if p]


def resolve(cfg: RunConfig) -> RunConfig:
    """`cfg` completed: the teacher's grounder filled in when none is named, so the run's record
    names what ran (a new config; `cfg` itself when complete)."""
    if cfg.grounder is not None:
        return cfg
    return replace(cfg, grounder=default_grounder(cfg.teacher))


def validate(cfg: RunConfig) -> None:
    """ConfigError unless every backend a complete `cfg` names is registered, its student can
    run it and its source spec parses."""
    for name, registry in REGISTRIES.items():
        try:
            registry[getattr(cfg, name)]
        except ValueError as e:
            raise ConfigError(name, str(e)) from None
    problem = getattr(STUDENTS[cfg.student], "config_problem", lambda cfg: None)(cfg)
    if problem:
        raise ConfigError(*problem)
    try:  # the spec only: a folder may appear before the run starts
        make_source(cfg.source, cfg.seed, cfg.frames_per_day, cfg.image_size, look=False)
    except ValueError as e:
        raise ConfigError("source", str(e)) from None


def check(cfg: RunConfig) -> RunConfig:
    """`cfg` resolved and validated: what a config made from a user's input goes through, once
    where it enters (the CLI, a flow's parameters, `Day.run` without given backends)."""
    cfg = resolve(cfg)
    validate(cfg)
    return cfg


@dataclass
class Backends:
    """Everything one operating day talks to; built once per day by `build_backends`."""

    pool: Pool
    source: FrameSource
    student: type[Student]  # the class: `from_config(cfg)` makes a base, `load(path)` a checkpoint
    teacher: Teacher
    grounder: Grounder
    embedder: Embedder
    strategy: Strategy
    image_features: Callable[[Any], ImageFeatures]  # from the day's gating student
    label_check: LabelCheck = field(default_factory=TrustAll)  # which answers may train


def build_backends(
    cfg: RunConfig, api_key: str | None = None, throttle: Throttle | None = None, **given: Any
) -> Backends:
    """The run's backends from its config; those in `given` (e.g. a fake teacher) are used as is.

    `throttle`: a factory of context managers; each request the teacher sends (given or built)
    is made inside a fresh one, e.g. a slot of a limit shared by many runs (None: no throttle).
    An unregistered name is the registry's UnknownName; `check` the config where it is made.
    """
    cfg = resolve(cfg)
    unknown = set(given) - {f.name for f in fields(Backends)}
    if unknown:
        raise TypeError(f"Backends has no {', '.join(sorted(unknown))}")
    make: dict[str, Callable[[], Any]] = {
        "pool": lambda: Pool(cfg.storage, robot_id=cfg.robot_id),
        "source": lambda: make_source(
            cfg.source, cfg.seed, cfg.frames_per_day, cfg.image_size, cfg.robot_id, cfg.world
        ),
        "student": lambda: STUDENTS[cfg.student],
        "teacher": lambda: TEACHERS[cfg.teacher](cfg, api_key),
        "grounder": lambda: GROUNDERS[cfg.grounder](cfg, api_key=api_key, throttle=throttle),
        "embedder": lambda: make_embedder(cfg.embedder, **EMBEDDERS[cfg.embedder].options(cfg)),
        "strategy": lambda: STRATEGIES[cfg.method](cfg),
        "image_features": lambda: functools.partial(IMAGE_FEATURES[cfg.image_features], cfg),
        "label_check": lambda: LABEL_CHECKS[cfg.label_check](cfg),
    }
    built = {k: given[k] if k in given else build() for k, build in make.items()}
    built["teacher"] = throttled(built["teacher"], throttle)
    return Backends(**built)
