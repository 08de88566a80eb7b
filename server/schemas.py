"""Pydantic schemas of the REST API (request bodies are validated: 422 names the field)."""
from __future__ import annotations

import re
import unicodedata
from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, BeforeValidator, ConfigDict, Field, field_validator

from server.config import STUDY_LIMITS, Layout
from server.models import as_utc

Name = Field(min_length=1, max_length=100)
# In UTC, every answer ends its times in "Z", and a browser does not read them as local time.
UTCTime = Annotated[datetime, AfterValidator(as_utc)]


def _integral(v):
    return int(v) if isinstance(v, float) and v.is_integer() else v


def whole(lo: int, hi: int):
    """An integer from lo to hi as JSON Schema's "integer" has it: 3 and 3.0, never "3" or true.

    The request bodies are strict (``strict=True``): before, pydantic's lax mode took
    ``"recruitment": 0`` for false and ``"iterations": "5"`` for 5, which the schema refuses."""
    return Annotated[int, Field(ge=lo, le=hi), BeforeValidator(_integral)]


#: Request bodies: unknown fields refused, and values only of the JSON type the schema gives.
REQUEST = ConfigDict(extra="forbid", strict=True)


class OptimizerSettings(BaseModel):
    """Algorithm 2 hyperparameters (paper defaults when omitted). N_query = participants x pairs, and
    n_sample must be at least N_query (a rule between fields JSON Schema cannot state: 422 naming
    optimizer)."""

    model_config = REQUEST
    n_top: whole(1, 1000) | None = None
    n_update: whole(1, 100_000) | None = None
    n_sample: whole(1, 100_000) | None = None
    n_forward: whole(2, 1000) | None = None


#: What :func:`_plain_text` lets through, as a JSON Schema ``pattern`` (the same in Python's ``re``, in
#: ECMA-262 and in jsonschema-rs): no control character (Unicode category Cc). An unpaired
#: surrogate, which it refuses too, is not a character JSON Schema can name; the descriptions say it.
PLAIN = r"[^\u0000-\u001f\u007f-\u009f]"
PLAIN_TEXT = f"^{PLAIN}*$"
#: A participant name: plain text that starts and ends with a character that is not a space
#: (``str.isspace``'s spaces, spelled out rather than ``\s``, whose engines differ).
VISIBLE = r"[^\u0000-\u0020\u007f-\u00a0\u1680\u2000-\u200a\u2028\u2029\u202f\u205f\u3000]"
PARTICIPANT_NAME = f"^{VISIBLE}({PLAIN}*{VISIBLE})?$"
ParticipantName = Annotated[str, Field(min_length=1, max_length=100, json_schema_extra={"pattern": PARTICIPANT_NAME})]
#: What ``completion_redirect`` accepts.
HTTP_ADDRESS = r"^https?://[A-Za-z0-9._~:/?#@!$&'*+,;=%-]+$"
Address = Annotated[str, Field(min_length=1, max_length=500, json_schema_extra={"pattern": HTTP_ADDRESS})]
NO_CONTROL = " No control characters or unpaired surrogates."


def _plain_text(v: str, what: str) -> str:
    """Refuse control characters (NUL cannot be stored by PostgreSQL) and unpaired surrogates."""
    if any(unicodedata.category(c) in ("Cc", "Cs") for c in v):
        raise ValueError(f"{what} must not contain control characters or unpaired surrogates")
    return v


#: The rules between fields of a new study that JSON Schema can state (:func:`server.services.create_study`
#: and the route enforce them): a completion_redirect only with recruitment, and a round of at least two
#: pairs, so one participant needs pairs_per_participant 2 or more. The third, n_sample >= participants x
#: pairs_per_participant, is arithmetic between fields, which it cannot: OptimizerSettings says it in words.
STUDY_RULES = {"allOf": [
    {"if": {"required": ["completion_redirect"], "properties": {"completion_redirect": {"type": "string"}}},
     "then": {"required": ["recruitment"], "properties": {"recruitment": {"const": True}}}},
    {"if": {"properties": {"participants": {"maxItems": 1}}},
     "then": {"properties": {"pairs_per_participant": {"not": {"const": 1}}}}},
]}


class StudyCreate(BaseModel):
    """A new study. A round has participants x pairs_per_participant pairs, at least 2 (with the default
    pairs_per_participant, from PREFNAV_STUDY_PAIRS_PER_PARTICIPANT, when it is not given)."""

    model_config = ConfigDict(**REQUEST, json_schema_extra=STUDY_RULES)
    name: str = Field(min_length=1, max_length=200, description="The study's name." + NO_CONTROL,
                      json_schema_extra={"pattern": PLAIN_TEXT})
    participants: list[ParticipantName] = Field(
        min_length=1, max_length=100, json_schema_extra={"uniqueItems": True}, description=(
            "The participants' names, unique, each 1-100 characters, not starting or ending with a space."
            + NO_CONTROL))
    layout: Layout | None = None
    agents: whole(*STUDY_LIMITS["agents"]) | None = None
    steps: whole(*STUDY_LIMITS["steps"]) | None = None
    pairs_per_participant: whole(*STUDY_LIMITS["pairs_per_participant"]) | None = None
    iterations: whole(*STUDY_LIMITS["iterations"]) | None = None
    validation_per_participant: whole(*STUDY_LIMITS["validation_per_participant"]) | None = None
    seed: whole(0, 2**31 - 1) | None = None
    auto_advance: bool | None = None
    watch_to_vote: bool | None = Field(None, description="Vote buttons enabled only after both runs were watched.")
    controller: Literal["policy", "scripted"] | None = None
    allow_equal: bool | None = Field(None, description='A third answer, "about equal" (off: forced choice, as in the paper). '
                                                        "Ties are stored, never fitted: the Bradley-Terry net has no tie term.")
    repeat_share: float | None = Field(None, ge=0.0, le=0.5, description=(
        "Share of a participant's earlier pairs shown again in a later round with the sides swapped "
        "(0: none, as in the paper). Repeats measure self-consistency and are never fitted twice."))
    shared_share: float | None = Field(None, ge=0.0, le=0.5, description=(
        "Per participant, pairs another participant answered, as a share of the participant's own answered pairs, "
        "shown in a later round (0: none): what the agreement between participants is computed on. Never fitted."))
    attention_rate: float | None = Field(None, ge=0.0, le=0.5, description=(
        "Share of a participant's pairs that are attention checks (0: none, as in the paper): one side a clean run, "
        "the other the same run with every robot frozen a third of the way in. Never fitted."))
    attention_fail_share: float | None = Field(None, ge=0.0, le=1.0, description=(
        "A participant is flagged when more than this share of their answered attention checks failed (default 0.25)."))
    recruitment: bool | None = Field(None, description=(
        "Open the study through one public link, /join/<token>?pid=<external id> (the answer's join_url, shown once): "
        "each external id gets the next free participant slot, the same one on a reload; a completion code is shown at the end."))
    completion_redirect: Address | None = Field(None, description=(
        "With recruitment: the http(s) address the participant is sent back to at the end (a recruitment platform's); "
        "no spaces or brackets. Refused without recruitment."))
    optimizer: OptimizerSettings | None = None

    @field_validator("completion_redirect")
    @classmethod
    def _redirect(cls, v: str | None) -> str | None:
        if v is None:
            return None
        if not re.fullmatch(r"https?://[A-Za-z0-9._~:/?#\[\]@!$&'*+,;=%-]+", v) or re.search(r"[()\[\]]", v):
            raise ValueError("must be an http:// or https:// address without spaces or brackets")
        return v

    @field_validator("name")
    @classmethod
    def _name(cls, v: str) -> str:
        return _plain_text(v, "the study name")

    @field_validator("participants")
    @classmethod
    def _names(cls, v: list[str]) -> list[str]:
        names = [_plain_text(n, "a participant name") for n in v]
        if any(not n or len(n) > 100 for n in names):
            raise ValueError("each participant name must have 1-100 characters")
        if any(n != n.strip() for n in names):
            # Refused, not stripped: "ann" and "ann " would be two names to the schema's
            # uniqueItems and one to the server (clients strip what people type: the dashboard, the CLI).
            raise ValueError("a participant name must not start or end with a space")
        if len(set(names)) != len(names):
            raise ValueError("participant names must be unique")
        return names


class ExclusionChange(BaseModel):
    """Exclude a participant's votes from the next training (``excluded`` true) or include them again."""
    model_config = REQUEST
    participant: str = Field(min_length=1, max_length=100, description="The participant's name in the study.")
    excluded: bool
    reason: Annotated[str, Field(max_length=500, json_schema_extra={"pattern": PLAIN_TEXT})] | None = Field(
        None, description="The experimenter's note, kept in the log." + NO_CONTROL)

    @field_validator("reason")
    @classmethod
    def _reason(cls, v: str | None) -> str | None:
        return None if v is None else _plain_text(v, "the reason")


class ParticipantLink(BaseModel):
    name: str
    token: str
    url: str


class StudyCreated(BaseModel):
    id: int
    name: str
    state: str
    participants: list[ParticipantLink]
    settings: dict
    join_url: str | None = None  #: studies with ``recruitment``: the public link (its token shown only here)


class Progress(BaseModel):
    name: str
    assigned: int
    voted: int


class JobStatus(BaseModel):
    kind: str
    iteration: int
    status: str
    attempts: int
    error: str | None
    progress: float
    not_before: UTCTime | None = None  #: a failed attempt's retry delay ends then


class StudyStatus(BaseModel):
    id: int
    name: str
    state: str
    iteration: int
    iterations: int
    prepared: int
    #: what the experimenter can do now; ``retry_job``: the latest job failed for good
    #: (``job.error`` says why), ``POST /api/studies/{id}/retry`` runs it again
    next_action: Literal["start_iteration", "wait_for_render", "wait_for_votes", "wait_for_training",
                         "start_validation", "retry_job", "none"]
    progress: list[Progress]
    job: JobStatus | None
    settings: dict
    w_best: list[float] | None
    created_at: UTCTime


class VoteIn(BaseModel):
    model_config = REQUEST
    query_id: whole(1, 2**31 - 1)
    choice: Literal["A", "B", "equal"] = Field(description='"equal" only in a study with allow_equal')
    request_id: str = Field(min_length=1, max_length=100, json_schema_extra={"pattern": PLAIN_TEXT}, description=(
        "The client's id of this vote: the same again is a replay, answered with the stored vote." + NO_CONTROL))

    @field_validator("request_id")
    @classmethod
    def _request_id(cls, v: str) -> str:
        return _plain_text(v, "request_id")


class VoteOut(BaseModel):
    vote_id: int
    query_id: int
    choice: str
    replayed: bool
    created_at: UTCTime


class Side(BaseModel):
    trajectory_id: int
    layout: str
    steps: int
    n_agents: int
    dt: float
    poses: list
    stop: list
    overlay: dict


class MeOut(BaseModel):
    name: str
    study_id: int
    study_name: str


class NextOut(BaseModel):
    status: Literal["pair", "waiting", "done"]
    title: str | None = None
    message: str | None = None
    query_id: int | None = None
    kind: str | None = None
    iteration: int | None = None
    pair_number: int | None = None
    pairs_this_round: int | None = None
    watch_to_vote: bool | None = None
    allow_equal: bool | None = None  #: the study takes "equal" (the same for every pair of a study)
    completion_code: str | None = None  #: recruitment studies, once done: the code for the recruitment platform
    completion_redirect: str | None = None  #: recruitment studies, once done: where to send the participant back
    A: Side | None = None
    B: Side | None = None


class FieldError(BaseModel):
    """One refused part of a request (422 only)."""

    loc: list[str | int] = Field(description='Where: "body", "query" or "path", then the field names '
                                             "(and list indices).")
    msg: str = Field(description="What is wrong with it, as a sentence.")
    type: str = Field(description='The kind of error: pydantic\'s ("missing", "string_too_long", ...), "value_error" '
                                  "for the server's own rules.")
    input: Any = Field(None, description="The value refused; a long one cut to its first 200 characters or to a "
                                         "note of its size; non-finite numbers and unpaired surrogates as text.")
    ctx: dict | None = Field(None, description="The rule's parameters (e.g. `le` of a bound).")


class ErrorOut(BaseModel):
    """The body of every 4xx answer (and of 503): ``detail`` always, the other fields where they apply.

    One shape for every refusal, whichever part of the server refuses: the token check (401,
    403), the routes (404, 409, 422), routing (404, 405), the body and head limits (413, 431)
    and the connection cap (503)."""

    model_config = ConfigDict(extra="allow")
    detail: str = Field(description="What went wrong, for people: names the field, the id or the state.")
    errors: list[FieldError] | None = Field(None, description="422: each refused field (what `detail` says, for programs).")
    field: str | None = Field(None, description="422 of one of the server's own cross-field rules: the field it names.")
    state: str | None = Field(None, description="409 of a move the study's state does not allow: the state.")
    iteration: int | None = Field(None, description="409 of a move the study's state does not allow: its iteration.")
    query_id: int | None = Field(None, description="409 of a request_id already used: the query it voted on.")
    choice: str | None = Field(None, description="409 of a contradicting vote: the choice already stored.")
    excluded: bool | None = Field(None, description="409 of an exclusion that changes nothing: the participant's.")
    allow_equal: bool | None = Field(None, description='409 of "equal" in a study that does not take it: false.')
