"""pineye serve's routes through Starlette's test client: the plan page says what the CLI
says, the JSON API is the CLI's --json, and every form field's bad values are refused on the
form with the CLI's message (4xx, never 500). One app (one warm-up) for the module."""

from __future__ import annotations

import html
import json
import re
import tempfile

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pineye import cli
from pineye.cli.run import UsageError
from pineye.model.patient import DEFAULT_PATIENT_FILE

from starlette import testclient as starlette_testclient
from pineye.web import service
from pineye.web.app import MAX_BODY_BYTES, create_app

GOOD = {"eye": "right", "direction": "exo", "deviation": "25", "procedure": "unilateral"}
TIMING_KEYS = ("steps", "wall_time_s")


@pytest.fixture(scope="module")
def client():
    with starlette_testclient.TestClient(create_app(warm=True)) as c:
        yield c


def page_text(r) -> str:
    return html.unescape(r.text)


def cli_run(capsys, argv):
    """(exit status, stdout, the error message) of the CLI in this process."""
    try:
        code = cli.main(argv)
    except SystemExit as exc:  # argparse errors
        code = exc.code
    out, err = capsys.readouterr()
    m = re.search(r"(?:error|no solution): (.*)$", err.strip())
    return code, out, (m.group(1) if m else "")


def without_timings(d):
    if isinstance(d, dict):
        return {k: without_timings(v) for k, v in d.items() if k not in TIMING_KEYS}
    if isinstance(d, list):
        return [without_timings(v) for v in d]
    return d


# ----------------------------------------------------------------------------- pages


def test_form_page(client):
    r = client.get("/")
    assert r.status_code == 200
    for name in ("eye", "direction", "deviation", "m_primary", "m_up-left", "refraction",
                 "axial_length", "patient_file", "procedure", "cap", *service.MODEL_FIELDS):
        assert f'name="{name}"' in r.text
    assert "not implemented" in r.text  # the nine-position fit, said on the form
    assert "default-src 'none'" in r.headers["content-security-policy"]
    assert client.get("/healthz").json()["warm"] is True
    assert client.get("/static/style.css").status_code == 200


def test_plan_page_says_what_the_cli_says(client, capsys):
    r = client.post("/plan", data=GOOD)
    assert r.status_code == 200
    text = page_text(r)
    code, out, _ = cli_run(capsys, ["plan", "--deviation", "25", "--exo"])
    assert code == 0
    # every line but the timings is the CLI's
    for line in out.splitlines():
        if "steps:" not in line and line.strip():
            assert line in text, line
    p = service._planning.plan(25.0, "exo")
    assert f'data-mm="{p.rounded_recession_mm:.1f}"' in r.text
    assert 'id="ninegaze-pre"' in r.text and 'id="ninegaze-post"' in r.text
    assert 'id="hess-chart"' in r.text and "data:image/png;base64," in r.text
    assert 'id="dose-response"' in r.text
    code, ng_out, _ = cli_run(capsys, ["ninegaze", "--deviation", "25", "--exo"])
    assert code == 0
    assert ng_out.strip() in text  # the nine-gaze table, as `pineye ninegaze` prints it


@pytest.mark.parametrize("procedure, extra", [("bilateral", {}),
                                              ("recess-resect", {}),
                                              ("bilateral", {"pathology": "overacting"})])
def test_two_muscle_pages_and_json(client, capsys, procedure, extra):
    """The two-muscle plans are the CLI's, with the model choices the form gives."""
    form = dict(GOOD, deviation="40", procedure=procedure, **extra)
    r = client.post("/plan", data=form)
    assert r.status_code == 200, page_text(r)
    flags = [f"--{k.replace('_', '-')}={v}" for k, v in extra.items()]
    code, out, _ = cli_run(capsys, ["plan", "--deviation", "40", "--exo", "--procedure",
                                    procedure, "--json", *flags])
    assert code == 0
    api = client.post("/api/plan", data=form)
    assert api.status_code == 200
    assert without_timings(api.json()) == without_timings(json.loads(out))
    for k, v in extra.items():
        assert api.json()[k] == v
        assert f'id="model-{k.replace("_", "-")}">{v}<' in r.text


def test_json_api_is_the_cli_json(client, capsys):
    code, out, _ = cli_run(capsys, ["plan", "--deviation", "25", "--exo", "--json"])
    assert code == 0
    expected = without_timings(json.loads(out))
    for r in (client.post("/api/plan", data=GOOD),
              client.post("/api/plan", json=GOOD),
              client.post("/plan", data=GOOD, headers={"accept": "application/json"})):
        assert r.status_code == 200
        assert r.headers["content-type"].startswith("application/json")
        assert without_timings(r.json()) == expected


PARETIC_ESO = dict(GOOD, direction="eso", deviation="20", pathology="paretic")


def nine_gaze_cells(page: str, table: str) -> dict:
    """{position: horizontal PD} of a nine-gaze table of the result page."""
    body = page[page.index(f'id="{table}"'):]
    body = body[:body.index("</table>")]
    return {p: float(v) for p, v in re.findall(r'data-position="([a-z-]+)"[^>]*>([-+0-9.]+)<',
                                               body)}


def test_paretic_esotropia_grows_in_abduction(client):
    """pathology=paretic plans an LR palsy for an esotropia (the CLI's --pathology paretic):
    the JSON names it, the lateral rectus carries a force ratio below 1, and the patient
    eye's esotropia is larger in abduction than in primary gaze (the palsied muscle pulls
    least where it is the agonist), larger than in adduction too."""
    api = client.post("/api/plan", data=PARETIC_ESO)
    assert api.status_code == 200, api.text
    d = api.json()
    assert (d["pathology"], d["pathology_muscle"], d["muscle"]) == ("paretic", "LR", "MR")
    assert 0 < d["force_ratio"] < 1
    r = client.post("/plan", data=PARETIC_ESO)
    assert r.status_code == 200, page_text(r)
    assert 'id="model-pathology">paretic<' in r.text
    assert "pathology: paretic: LR maximal force" in page_text(r)  # the plan text
    pre = nine_gaze_cells(r.text, "ninegaze-pre")
    assert pre["primary"] == pytest.approx(-20.0, abs=0.1)
    # the right eye abducts in right gaze (the nine-gaze text's own label says so)
    assert re.search(r"^\s+right abd\b", page_text(r), re.M)
    assert pre["right"] < pre["primary"] < pre["left"]


def test_dose_response_is_the_plans_eye():
    """The dose-response curve is the planned eye's (its pathology and command): at 0 mm it
    is the measured deviation, and it crosses zero at the plan's exact recession. (The curve
    holds the command the recession fit holds, the aligned eye's: for a comitant eye its
    cyclovertical share is primary gaze's, not the unoperated eye's own position, so at
    0 mm it reads 24.81 for the 25 PD exotropia: within 0.25 PD of the measurement.)"""
    import numpy as np

    for form in (GOOD, PARETIC_ESO):
        result = service.plan_from_form(form)
        dr, p = result.dose_response, result.plan_json
        sign = 1.0 if p["kind"] == "exo" else -1.0
        assert dr.recessions_mm[0] == 0.0
        assert dr.horizontal_pd[0] == pytest.approx(sign * p["deviation_pd"], abs=0.25)
        xs, ys = np.array(dr.recessions_mm), np.array(dr.horizontal_pd)
        k = np.searchsorted(xs, p["recession_mm"])
        assert ys[k - 1] * sign > 0 > ys[k] * sign  # the sign change brackets r*


def test_wrapped_paths_are_named_in_the_result(client):
    form = dict(GOOD, paths="wrapped")
    r = client.post("/plan", data=form)
    assert r.status_code == 200, page_text(r)
    assert 'id="model-paths">wrapped<' in r.text
    assert "muscle paths: wrapped" in page_text(r)  # the plan text
    assert "muscle paths wrapped" in page_text(r)  # the nine-gaze text
    assert client.post("/api/plan", data=form).json()["paths"] == "wrapped"
    assert '<option value="wrapped" selected>' in r.text  # the form keeps the choice


@pytest.mark.parametrize("name", service.MODEL_FIELDS)
def test_bad_model_choice_names_its_field(client, name):
    flag = "--" + name.replace("_", "-")
    api = client.post("/api/plan", data=dict(GOOD, **{name: "foo"}))
    assert api.status_code == 400
    assert api.json()["field"] == name
    assert api.json()["error"].startswith(f"argument {flag}: invalid choice: 'foo'")
    r = client.post("/plan", data=dict(GOOD, **{name: "foo"}))
    assert r.status_code == 400 and f'id="error-{name}"' in r.text


def test_generated_left_myopic_eye(client):
    r = client.post("/plan", data=dict(GOOD, eye="left", refraction="-6"))
    assert r.status_code == 200
    text = page_text(r)
    assert "left eye, patient myopic_-6D" in text
    r = client.post("/plan", data=dict(GOOD, axial_length="25"))
    assert r.status_code == 200 and "axial_25mm" in page_text(r)


def test_nine_position_table_is_shown_not_fitted(client):
    form = dict(GOOD, deviation="", direction="", m_primary="25", m_right="22", m_left="28")
    r = client.post("/plan", data=form)
    assert r.status_code == 200
    text = page_text(r)
    assert service.NINE_FIT_NOTICE in text
    assert "is the primary position of the nine-position table" in text
    assert 'id="ninegaze-measured"' in r.text
    plain = client.post("/plan", data=GOOD)
    # the same plan as the primary value alone: the table changes nothing
    dose = re.search(r'id="dose" data-mm="([0-9.]+)"', r.text).group(1)
    assert dose == re.search(r'id="dose" data-mm="([0-9.]+)"', plain.text).group(1)


# ----------------------------------------------------------------------------- bad input

# (form changes, the equivalent CLI command line: its message must be on the page)
CLI_EQUIVALENTS = [
    ({"deviation": "abc"}, ["plan", "--deviation=abc", "--exo"]),
    ({"deviation": ""}, ["plan", "--exo"]),
    ({"deviation": "nan"}, ["plan", "--deviation=nan", "--exo"]),
    ({"deviation": "-5"}, ["plan", "--deviation=-5", "--exo"]),
    ({"deviation": "0"}, ["plan", "--deviation=0", "--exo"]),
    ({"deviation": "200"}, ["plan", "--deviation=200", "--exo"]),
    ({"direction": ""}, ["plan", "--deviation=25"]),
    ({"cap": "x"}, ["plan", "--deviation=25", "--exo", "--cap=x"]),
    ({"cap": "0"}, ["plan", "--deviation=25", "--exo", "--cap=0"]),
    ({"cap": "-1"}, ["plan", "--deviation=25", "--exo", "--cap=-1"]),
    ({"cap": "inf"}, ["plan", "--deviation=25", "--exo", "--cap=inf"]),
    ({"cap": "30"}, ["plan", "--deviation=25", "--exo", "--cap=30"]),
    ({"procedure": "x"}, ["plan", "--deviation=25", "--exo", "--procedure=x"]),
    ({"share": "0.4"}, ["plan", "--deviation=25", "--exo", "--share=0.4"]),
    ({"procedure": "bilateral", "share": "2"},
     ["plan", "--deviation=25", "--exo", "--procedure=bilateral", "--share=2"]),
    ({"procedure": "bilateral", "share": "x"},
     ["plan", "--deviation=25", "--exo", "--procedure=bilateral", "--share=x"]),
    ({"procedure": "recess-resect", "resect_cap": "99"},
     ["plan", "--deviation=25", "--exo", "--procedure=recess-resect", "--resect-cap=99"]),
    ({"procedure": "recess-resect", "criterion": "best"},
     ["plan", "--deviation=25", "--exo", "--procedure=recess-resect", "--criterion=best"]),
    ({"resect_cap": "5"}, ["plan", "--deviation=25", "--exo", "--resect-cap=5"]),
    ({"refraction": "x"}, ["patient", "--refraction=x", "--out=OUT"]),
    ({"refraction": "-30"}, ["patient", "--refraction=-30", "--out=OUT"]),
    ({"refraction": "nan"}, ["patient", "--refraction=nan", "--out=OUT"]),
    ({"axial_length": "x"}, ["patient", "--axial-length=x", "--out=OUT"]),
    ({"axial_length": "50"}, ["patient", "--axial-length=50", "--out=OUT"]),
    ({"refraction": "-3", "axial_length": "25"},
     ["patient", "--refraction=-3", "--axial-length=25", "--out=OUT"]),
    ({"eye": "top"}, ["patient", "--side=top", "--out=OUT"]),
    ({"pathology": "foo"}, ["plan", "--deviation=25", "--exo", "--pathology=foo"]),
    ({"paths": "bent"}, ["plan", "--deviation=25", "--exo", "--paths=bent"]),
]


@pytest.mark.parametrize("change, argv", CLI_EQUIVALENTS,
                         ids=[" ".join(a[1:]) for _, a in CLI_EQUIVALENTS])
def test_bad_value_refused_with_the_cli_message(client, capsys, tmp_path, change, argv):
    out_file = tmp_path / "p.urdf"
    argv = [a.replace("OUT", str(out_file)) for a in argv]
    code, _, message = cli_run(capsys, argv)
    assert code in (2, 3) and message  # 2: bad input, 3: the model has no answer
    assert not out_file.exists()
    r = client.post("/plan", data=dict(GOOD, **change))
    assert r.status_code == 400
    assert "Traceback" not in r.text
    assert message in page_text(r)
    assert 'id="plan-form"' in r.text  # refused on the form, values kept
    api = client.post("/api/plan", data=dict(GOOD, **change))
    assert api.status_code == 400 and api.json()["error"] == message


@pytest.mark.parametrize("change, words", [
    ({"direction": "up"}, "kind ('exo' = exotropia, 'eso' = esotropia) must be one of 'exo', 'eso', got 'up'"),
    ({"deviation": "", "m_primary": "x"}, "nine-position table, primary: invalid float value"),
    ({"m_up": "inf"}, "nine-position table, up: must be a finite number"),
    ({"m_down": "500"}, "nine-position table, down: 500 PD is beyond 100 PD"),
    ({"deviation": "", "m_primary": "0"}, "0 PD is no deviation"),
    ({"deviation": "", "direction": "eso", "m_primary": "20"}, "is an exodeviation"),
])
def test_bad_value_without_a_cli_flag(client, change, words):
    r = client.post("/plan", data=dict(GOOD, **change))
    assert r.status_code == 400
    assert words in page_text(r)


def _upload(client, content: bytes, name="eye.urdf", **change):
    return client.post("/plan", data=dict(GOOD, **change),
                       files={"patient_file": (name, content, "application/xml")})


def test_upload_plans_the_uploaded_eye(client, tmp_path, monkeypatch):
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # where a spooled upload would go
    r = _upload(client, DEFAULT_PATIENT_FILE.read_bytes(), "my_patient.urdf")
    assert r.status_code == 200
    assert "patient emmetropic" in page_text(r)
    assert list(tmp_path.iterdir()) == []  # nothing written to disk


XXE = DEFAULT_PATIENT_FILE.read_text().replace(
    "<robot", '<!DOCTYPE robot [<!ENTITY xxe SYSTEM "file:///etc/passwd">]>\n<robot', 1)


@pytest.mark.parametrize("content, words", [
    # the input rule refuses any document type or entity declaration before parsing
    (XXE.replace('description="', 'description="&xxe;', 1).encode(), "declares a document type"),
    (XXE.replace("</robot>", "<x>&xxe;</x></robot>", 1).encode(), "declares a document type"),
    (('<?xml version="1.0"?><!DOCTYPE l [<!ENTITY a "aaaaaaaaaa">'
      + "".join(f'<!ENTITY {c} "{("&" + p + ";") * 10}">' for p, c in zip("abcdefgh", "bcdefghi"))
      + ']><robot name="&i;"/>').encode(), "declares a document type"),
    (b"\xff\xfe not text", "cannot be read"),
    (b"this is not xml", "not well-formed XML"),
    (b"<robot/>", "no <link name='globe'>"),
])
def test_upload_refused_safely(client, content, words):
    r = _upload(client, content)
    assert r.status_code == 400
    text = page_text(r)
    assert words in text
    assert "root:" not in text  # no file content leaked


def test_upload_conflicts(client):
    r = _upload(client, DEFAULT_PATIENT_FILE.read_bytes(), eye="left")
    assert r.status_code == 400 and "describes a right eye; the form says left" in page_text(r)
    r = _upload(client, DEFAULT_PATIENT_FILE.read_bytes(), refraction="-3")
    assert r.status_code == 400 and "not both" in page_text(r)


def test_too_large_requests_are_refused(client):
    r = _upload(client, b"x" * (MAX_BODY_BYTES + 1))
    assert r.status_code == 413 and "larger than" in r.text
    r = client.post("/api/plan", content=b"{" + b" " * MAX_BODY_BYTES + b"}",
                    headers={"content-type": "application/json"})
    assert r.status_code == 413 and "larger than" in r.json()["error"]


@pytest.mark.parametrize("body, ctype", [
    (b"--x\r\nContent-Disposition: form-data\r\n\r\nbroken", "multipart/form-data; boundary=x"),
    (b"{not json", "application/json"),
    (b"[1, 2]", "application/json"),
    (b"\x00\xff=%zz&&=", "application/x-www-form-urlencoded"),
])
def test_malformed_bodies_are_4xx(client, body, ctype):
    for path in ("/plan", "/api/plan"):
        r = client.post(path, content=body, headers={"content-type": ctype})
        assert 400 <= r.status_code < 500, (path, r.status_code, r.text[:300])


FIELDS = ("eye", "direction", "deviation", "procedure", "cap", "share", "resect_cap",
          "criterion", "refraction", "axial_length", "m_primary", "m_right",
          *service.MODEL_FIELDS)


@settings(deadline=None, max_examples=40, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.dictionaries(st.sampled_from(FIELDS),
                       st.one_of(st.text(max_size=12),
                                 st.floats(allow_nan=True).map(repr),
                                 st.sampled_from(["", "25", "-6", "right", "bilateral", "eso"])),
                       max_size=5))
def test_no_field_value_gives_a_500(client, change):
    r = client.post("/plan", data=dict(GOOD, **change))
    assert r.status_code in (200, 400), r.text[:300]
    assert "Traceback" not in r.text


def test_host_guard_and_cli_registration():
    app = create_app(warm=False, allowed_hosts=["127.0.0.1", "localhost"])
    with starlette_testclient.TestClient(app, base_url="http://evil.example") as c:
        assert c.get("/").status_code == 400
    with starlette_testclient.TestClient(app, base_url="http://127.0.0.1:8000") as c:
        assert c.get("/").status_code == 200
    args = cli.build_parser().parse_args(["serve"])
    assert (args.host, args.port) == ("127.0.0.1", 8000)
    with pytest.raises(UsageError, match="invalid port 'http'"):
        cli.build_parser().parse_args(["serve", "--port", "http"])


def test_probability_of_success_per_option(client, monkeypatch):
    """Ticked, the page shows the dose-under-uncertainty table and chart of the command
    line's `--uncertainty` (small draws here: the shapes tests/test_uncertainty.py compiled);
    the JSON carries it; a bilateral plan with its own share says why it has none."""
    from pineye.surgery.uncertainty import dose_uncertainty

    monkeypatch.setattr(service, "UNCERTAINTY_DRAWS", 3)
    r = client.post("/plan", data=dict(GOOD, uncertainty="on"))
    assert r.status_code == 200, page_text(r)
    assert 'id="uncertainty-table"' in r.text and 'id="uncertainty-chart"' in r.text
    api = client.post("/api/plan", data=dict(GOOD, uncertainty="on")).json()
    u = api["uncertainty"]
    ref = dose_uncertainty(float(GOOD["deviation"]), GOOD["direction"], draws=3)
    assert [o["recession_mm"] for o in u["options"]] == [o.recession_mm for o in ref.options]
    assert u["best_option_mm"] == ref.best_option_mm
    two = client.post("/plan", data=dict(GOOD, uncertainty="on", procedure="bilateral",
                                         share="0.4"))
    assert two.status_code == 200 and "leave the share empty" in page_text(two)
