"""The hostile-input campaign's quick profile (seeded, part of ``make test``) and its regressions.

See ``campaign.py`` for the mutations and the contract; ``scripts/fuzz.py`` is the long profile.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

sys.path.insert(0, str(Path(__file__).parent))
import campaign as c  # noqa: E402

QUICK_CASES = 30  # about a second each (info, run twice, eval)
REGRESSIONS = Path(__file__).parent / "regressions"


@pytest.fixture(scope="module")
def bases(tmp_path_factory: pytest.TempPathFactory) -> c.Bases:
    return c.make_bases(tmp_path_factory.mktemp("bases"))


def _judge(case: c.Case, bases: c.Bases, work: Path) -> list[str]:
    log_name = c.CONTAINERS[case.container][0]
    return [f"{o.command}: {v}" for o in c.run_case(case, bases, work)
            for v in c.violations(o, log_name)]


cases = st.one_of(*(
    st.builds(c.Case, container=st.sampled_from(sorted(c.CONTAINERS)),
              kind=st.sampled_from(c.BYTE_KINDS + c.VALUE_KINDS),
              seed=st.integers(0, 2**31 - 1), topic=st.sampled_from(c.TOPICS[p]),
              pipeline=st.just(p))
    for p in c.PIPELINES))


@settings(max_examples=QUICK_CASES, derandomize=True, deadline=None, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(case=cases)
def test_every_input_fault_meets_the_contract(bases, tmp_path_factory, case: c.Case) -> None:
    found = _judge(case, bases, tmp_path_factory.mktemp("case"))
    assert not found, (case, found)


@pytest.mark.parametrize("case", c.load_regressions(REGRESSIONS), ids=lambda k: k.name)
def test_saved_regression(bases, tmp_path: Path, case: c.Case) -> None:
    found = _judge(case, bases, tmp_path)
    assert not found, (case, found)


def test_the_oracle_catches_what_it_must(tmp_path: Path) -> None:
    """The judge is not vacuous: a traceback, exit 1, two error lines, a missing output and a
    staging folder left behind are each reported."""
    ok = c.Outcome("run", 3, "scanloc: error: x.mcap: bad\n")
    assert c.violations(ok, "x.mcap") == []
    assert "exit 1" in c.violations(c.Outcome("run", 1, "scanloc: internal error: X\n"), "x.mcap")
    assert "traceback" in c.violations(c.Outcome("run", 3, "Traceback (most\n"), "x.mcap")
    assert "2 error lines" in c.violations(
        c.Outcome("run", 3, "scanloc: error: x.mcap\nscanloc: error: x.mcap\n"), "x.mcap")
    assert c.violations(c.Outcome("run", 3, "scanloc: error: bad\n"), "x.mcap")[0].startswith(
        "error does not name the file")
    out = tmp_path / "o"
    out.mkdir()
    (out / "manifest.json").write_text('{"status": "complete", "outputs": ["manifest.json", '
                                       '"trajectory_iekf.tum"]}')
    assert c.output_violations(out)[0].startswith("outputs")
    (tmp_path / ".o.scanloc-abc").mkdir()
    assert c.output_violations(out)[0].startswith("staging left behind")
