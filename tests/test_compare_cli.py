"""``gal compare`` on a generated family: the table, --json and the plot."""

from __future__ import annotations

import json

from gal_ppl.cli import main


def test_compare_family_json_and_plot(tmp_path, capsys):
    png = tmp_path / "cmp.png"
    rc = main(["compare", "--family", "relation", "--objects", "4", "--problems", "2", "--inference",
               "exact", "mcsat:proposal=prior", "--json", "--plot", str(png)])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    rows = {(r["problem"], r["spec"]): r for r in out["rows"]}
    assert len(rows) == 4
    for (pid, spec), r in rows.items():
        assert r["error"] is None and r["reference_used"] == "exact"
        if spec == "exact":
            assert r["reference"]
        else:
            assert r["error_max"] < 0.1
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_compare_falls_back_to_a_long_mcsat_reference_and_says_so(capsys):
    rc = main(["compare", "--family", "relation", "--objects", "30", "--problems", "1",
               "--inference", "exact", "mcsat:proposal=prior"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "errors against: mcsat" in text and "infeasible" in text


def test_compare_needs_problems(capsys):
    assert main(["compare"]) == 1
    assert "MODEL and DATA, or --family" in capsys.readouterr().err
