"""Things that must fit, in real Chromium (tests/test_web_support.py), from issue #16: the
"Recent events" box ends on a whole row, the composer's choices show their longest option, and
the experimenter's charts have round ticks inside the canvas and say what the dashed lines are."""

from __future__ import annotations

import math
import random
from itertools import pairwise
from typing import Any

import pytest
from test_server_support import wait_for
from test_web_support import EXP, OP, Stack, Tab, open_panel, sync_api

expect = sync_api.expect
pytestmark = [pytest.mark.slow, pytest.mark.browser]

# The rows of #events against the list's visible box (before any scrolling).
EVENT_ROWS = """() => { const ul = document.querySelector('#events');
  const box = ul.getBoundingClientRect();
  const rows = [...ul.children].map((li) => li.getBoundingClientRect());
  const whole = rows.filter((r) => r.bottom <= box.bottom + 1);
  const note = document.querySelector('#events-more');
  return {bottom: box.bottom, scrollTop: ul.scrollTop, rows: rows.length,
    overflow: ul.scrollHeight - ul.clientHeight,
    lastWhole: whole.length ? whole[whole.length - 1].bottom : null,
    partial: rows.filter((r) => r.top < box.bottom - 1 && r.bottom > box.bottom + 1).length,
    note: note.checkVisibility() ? note.textContent : ''}; }"""
ENDS_ON_A_ROW = f"""() => {{ const e = ({EVENT_ROWS})();
  return e.overflow > 0 && e.partial === 0 && Math.abs(e.lastWhole - e.bottom) <= 1; }}"""


def _answer_some(stack: Stack, sid: str, n: int) -> None:
    """Answers through the API (as a second operator would), to the questions open at start
    (the robot does not ask an answered question again for a while)."""
    with stack.server.client(OP) as op:
        for _ in range(n):
            wait_for(lambda: op.get(f"/sessions/{sid}/questions").json(), 15.0, "a question")
            q = op.get(f"/sessions/{sid}/questions").json()[0]
            op.post(f"/sessions/{sid}/questions/{q['id']}/answer", json={"answer": "no"})


def _tell(stack: Stack, sid: str, n: int) -> None:
    """Statements through the API: each adds a row to the events, some long enough to wrap."""
    refs = [("inside", "study"), ("in front of", "checkers table"), ("behind", "filing cabinet"),
            ("left of", "the cop")]
    with stack.server.client(OP) as op:
        for i in range(n):
            relation, reference = refs[i % len(refs)]
            r = op.post(f"/sessions/{sid}/statements", json={
                "positive": i % 2 == 0, "relation": relation,
                "reference": reference.removeprefix("the ")})
            assert r.status_code in (200, 201), r.text


def test_events_list_ends_on_a_whole_row(stack: Stack, tab: Tab) -> None:
    sid = stack.new_session()
    page = open_panel(stack, tab, sid)
    page.set_viewport_size({"width": 1440, "height": 900})
    _tell(stack, sid, 16)
    page.wait_for_function("() => document.querySelectorAll('#events li').length >= 16",
                           timeout=20000)
    for size in ((1440, 900), (1024, 768), (1440, 900)):  # rows re-wrap: refitted on resize
        page.set_viewport_size({"width": size[0], "height": size[1]})
        try:
            page.wait_for_function(ENDS_ON_A_ROW, timeout=5000)
        except sync_api.TimeoutError:
            pytest.fail(f"at {size}: {page.evaluate(EVENT_ROWS)}")
        got = page.evaluate(EVENT_ROWS)
        assert got["scrollTop"] == 0
        # There are more, and the card says so.
        assert got["note"].endswith("older below: scroll the list."), got
        assert int(got["note"].split()[0]) >= 1
    # New rows (arriving on top) refit the box at once.
    rows = page.evaluate("() => document.querySelectorAll('#events li').length")
    first = page.text_content("#events li")
    _tell(stack, sid, 1)
    page.wait_for_function("(t) => document.querySelector('#events li').textContent !== t",
                           arg=first, timeout=10000)
    assert page.evaluate(ENDS_ON_A_ROW), page.evaluate(EVENT_ROWS)
    assert page.evaluate("() => document.querySelectorAll('#events li').length") >= rows
    # Scrolled to the end, nothing is left below and the note goes.
    page.evaluate("() => { const ul = document.querySelector('#events');"
                  " ul.scrollTop = ul.scrollHeight; }")
    expect(page.locator("#events-more")).to_be_hidden()
    tab.check_console()


# For each <select> of the composer: the widest option's text (a canvas in the select's own
# font), the room for text inside it, and how wide it would be left to its content.
SELECT_FIT = """() => [...document.querySelectorAll('#composer select')].map((sel) => {
  const cs = getComputedStyle(sel);
  const ctx = document.createElement('canvas').getContext('2d');
  ctx.font = cs.font;
  const texts = [...sel.options].map((o) => o.textContent);
  const widest = Math.max(...texts.map((t) => ctx.measureText(t).width));
  const probe = sel.cloneNode(true);
  probe.style.cssText = 'position:absolute;visibility:hidden;width:auto;min-width:0;'
    + 'max-width:none;flex:none';
  sel.parentElement.append(probe);
  const natural = probe.getBoundingClientRect().width;
  probe.remove();
  return {name: sel.name, texts, widest, natural, width: sel.getBoundingClientRect().width,
    room: sel.clientWidth - parseFloat(cs.paddingLeft) - parseFloat(cs.paddingRight)}; })"""


@pytest.mark.parametrize("size", [(1440, 900), (1024, 768), (800, 900)])
def test_composer_choices_show_their_longest_option(stack: Stack, tab: Tab,
                                                    size: tuple[int, int]) -> None:
    sid = stack.new_session()
    page = open_panel(stack, tab, sid)
    page.set_viewport_size({"width": size[0], "height": size[1]})
    vocab = stack.api.get(f"/sessions/{sid}/vocabulary").json()
    for relation in vocab["relations"]:  # the references change with the relation
        page.select_option("select[name=relation]", relation)
        for s in page.evaluate(SELECT_FIT):
            # As wide as Chromium makes it when it may size it to its options (text, padding,
            # the arrow), and the text alone fits inside the padding.
            assert s["width"] >= s["natural"] - 0.5, (size, relation, s)
            assert s["widest"] <= s["room"], (size, relation, s)
    assert page.evaluate("() => document.documentElement.scrollWidth"
                         " <= document.documentElement.clientWidth")
    tab.check_console()


def _is_round_step(step: float) -> bool:
    """1, 2 or 5 x 10^k (up to the rounding of a difference of two large ticks)."""
    return any(math.isclose(step, m * 10.0**k, rel_tol=1e-6) for m in (1, 2, 5)
               for k in range(-12, 13))


def _is_multiple(value: float, step: float) -> bool:
    q = value / step
    return abs(q - round(q)) <= 1e-6 * max(1.0, abs(q))


def _assert_nice(ticks: list[float], lo: float, hi: float, max_count: int) -> None:
    assert 1 <= len(ticks) <= max(3, max_count), (lo, hi, max_count, ticks)
    assert all(lo - 1e-9 * abs(hi - lo) <= t <= hi + 1e-9 * abs(hi - lo) for t in ticks)
    if len(ticks) > 1:
        step = ticks[1] - ticks[0]
        assert _is_round_step(step), (lo, hi, ticks)
        assert all(math.isclose(b - a, step, rel_tol=1e-6) for a, b in pairwise(ticks))
        assert all(_is_multiple(t, step) for t in ticks), ticks


def test_nice_ticks(stack: Stack, tab: Tab) -> None:
    page = tab.page
    page.goto("/experimenter.html")  # any page of the server: the module is imported there
    page.wait_for_load_state("load")
    nice = "(args) => import('/js/plots.js').then((m) => args.map((a) => m.niceTicks(...a)))"
    fixed = [[0, 18.3, 5], [-5.82, 5.76, 5], [0, 1, 6], [1, 0, 6], [0.3, 0.7, 5], [2, 2, 5]]
    assert page.evaluate(nice, fixed) == [[0, 5, 10, 15], [-4, -2, 0, 2, 4],
                                          [0, 0.2, 0.4, 0.6, 0.8, 1], [0, 0.2, 0.4, 0.6, 0.8, 1],
                                          [0.3, 0.4, 0.5, 0.6, 0.7], [2]]
    rng = random.Random(7)
    cases = []
    for _ in range(300):
        lo = rng.uniform(-1, 1) * 10 ** rng.uniform(-3, 5)
        cases.append([lo, lo + 10 ** rng.uniform(-4, 6), rng.randint(2, 12)])
    for (lo, hi, n), ticks in zip(cases, page.evaluate(nice, cases), strict=True):
        _assert_nice(ticks, lo, hi, n)
    tab.check_console()


CHART_TICKS = """(ids) => ids.map((id) => { const c = document.getElementById(id);
  return {id, size: c.chartSize, client: [c.clientWidth, c.clientHeight],
          labels: c.tickLabels}; })"""


def _check_chart(chart: dict[str, Any]) -> None:
    size, labels = chart["size"], chart["labels"]
    assert size and labels, chart
    assert abs(chart["client"][0] - size["width"]) <= 1, chart  # boxes in the shown pixels
    for lab in labels:
        x0, y0, x1, y1 = lab["box"]
        assert 0 <= x0 < x1 <= size["width"] and 0 <= y0 < y1 <= size["height"], (chart["id"],
                                                                                   lab)
    for axis in ("x", "y"):
        values = [lab["value"] for lab in labels if lab["axis"] == axis]
        assert len(values) >= 2, (chart["id"], axis, labels)
        step = values[1] - values[0]
        assert _is_round_step(abs(step)), (chart["id"], axis, values)
        assert all(_is_multiple(v, step) for v in values), values


@pytest.mark.parametrize("size", [(1440, 900), (800, 900)])
def test_plots_have_round_ticks_inside_and_explain_the_dashed_lines(
        stack: Stack, tab: Tab, size: tuple[int, int]) -> None:
    sid = stack.new_session()
    _answer_some(stack, sid, 1)  # human inputs: the dashed lines
    _tell(stack, sid, 1)
    wait_for(lambda: len(stack.events(sid, "belief_summary")) >= 6, 20.0, "six policy steps")
    page = tab.page
    page.set_viewport_size({"width": size[0], "height": size[1]})
    page.goto(f"/experimenter.html?token={EXP}")
    page.locator(f'tr[data-session="{sid}"] button[data-act=plots]').click()
    page.wait_for_function("() => document.getElementById('plot-mean').tickLabels?.length",
                           timeout=10000)
    for chart in page.evaluate(CHART_TICKS, ["plot-rooms", "plot-mean"]):
        _check_chart(chart)
    # Wide tick labels at both ends of both axes (a tick at each corner): still inside.
    page.evaluate("""() => import('/js/plots.js').then((m) => {
        const div = document.createElement('div');
        div.style.width = '420px';
        div.innerHTML = '<canvas id="plot-probe"></canvas>';
        document.querySelector('#plots-card').append(div);
        m.lineChart(div.firstChild, {title: 'probe', yLabel: 'v', series: [{name: 'v',
          color: '#000', points: [[0, -20000], [10000, 20000]]}]}); })""")
    (probe,) = page.evaluate(CHART_TICKS, ["plot-probe"])
    _check_chart(probe)
    assert {lab["text"] for lab in probe["labels"]} >= {"0", "10000", "-20000", "20000"}
    # The dashed lines are explained in words beside the charts, visibly.
    legend = page.locator("#plots-card .legend", has_text="Dashed vertical lines")
    expect(legend).to_be_visible()
    text = legend.inner_text()
    assert "green" in text and "statement" in text and "purple" in text and "answer" in text
    # Just under a chart (one snapshot: the card may still be scrolling into view).
    gap = page.evaluate("""() => { const p = [...document.querySelectorAll('#plots-card .legend')]
        .find((e) => e.textContent.includes('Dashed vertical lines')).getBoundingClientRect();
      return Math.min(...['plot-rooms', 'plot-mean'].map((id) =>
        Math.abs(p.top - document.getElementById(id).getBoundingClientRect().bottom))); }""")
    assert gap < 40, f"the legend is {gap:.0f} px from the charts"
    tab.check_console()
