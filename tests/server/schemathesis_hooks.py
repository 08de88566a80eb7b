"""Hooks of the schemathesis run in ``test_fuzz_openapi.py`` (loaded by the ``schemathesis`` command
through ``SCHEMATHESIS_HOOKS``; not a test module).

- Tokens: the admin's for the experimenter routes, a participant's for ``/api/me``, from
  ``PREFNAV_FUZZ_ADMIN`` and ``PREFNAV_FUZZ_PARTICIPANT``. ``ignored_auth`` removes or spoils
  them itself to see that each route refuses.
- One rule of ``POST /api/studies`` JSON Schema cannot state: ``optimizer.n_sample`` must be at
  least participants x pairs_per_participant (arithmetic between fields). Schema-valid bodies
  that break it are left out of the positive cases, since the server rightly refuses them (422
  naming ``optimizer``; ``test_fuzz_openapi.py`` checks that answer itself). Nothing else is
  filtered or excused.
"""
from __future__ import annotations

import os

import schemathesis

#: The default pairs per participant of a study (StudyDefaults; the test server sets none).
DEFAULT_PAIRS = 2


@schemathesis.auth(refresh_interval=None)
class Tokens:
    def get(self, case, ctx):
        return os.environ["PREFNAV_FUZZ_PARTICIPANT" if ctx.operation.path.startswith("/api/me")
                          else "PREFNAV_FUZZ_ADMIN"]

    def set(self, case, data, ctx):
        case.headers = case.headers or {}
        case.headers["Authorization"] = f"Bearer {data}"


def breaks_sample_rule(body) -> bool:
    """Whether a study body asks for fewer candidates (n_sample) than a round has pairs."""
    if not isinstance(body, dict) or not isinstance(body.get("optimizer"), dict):
        return False
    n_sample, names, pairs = body["optimizer"].get("n_sample"), body.get("participants"), body.get("pairs_per_participant")
    if not isinstance(n_sample, int) or not isinstance(names, list):
        return False
    pairs = pairs if isinstance(pairs, int) and not isinstance(pairs, bool) else DEFAULT_PAIRS
    return n_sample < len(names) * pairs


@schemathesis.hook("filter_case").apply_to(method="POST", path="/api/studies")
def within_the_sample_rule(context, case) -> bool:
    meta = case.meta
    positive = meta is None or meta.generation.mode.is_positive
    return not (positive and breaks_sample_rule(case.body))
