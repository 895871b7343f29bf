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


def test_compare_panel_shows_both_exact_methods_beside_mcsat_as_rows(capsys):
    # issue 22 item 6: at 20 objects conditioning refuses (a row with its cost and reason),
    # lifted is exact (its cost and bound), MC-SAT beside them (its s.e.)
    rc = main(["compare", "--panel", "--objects", "20", "--pointed", "2", "--inference",
               "exact:method=condition", "exact:method=lifted", "mcsat"])
    assert rc == 0
    lines = capsys.readouterr().out.splitlines()
    assert "20 objects, G = {o0, o1}" in lines[0] and "errors against exact:method=lifted" in lines[0]
    assert lines[1].split()[:4] == ["strategy", "method", "status", "seconds"] and "bound" in lines[1]
    rows = {ln.split()[0]: ln for ln in lines[2:] if not ln.startswith(" ")}
    cond, lifted, mc = rows["exact:method=condition"], rows["exact:method=lifted"], rows["mcsat"]
    assert cond.split()[1:3] == ["conditioning", "refused"] and "4.2e+08" in cond
    why = lines[lines.index(cond) + 1]
    assert why.strip().startswith("refused:") and "max_cost" in why
    assert lifted.split()[1:3] == ["lifted", "exact"] and "-23.6817" in lifted and "o16 red 0.563" in lifted
    assert "converged" in mc and "-23.6817" in mc


def test_compare_panel_json(capsys):
    rc = main(["compare", "--panel", "--objects", "8", "--pointed", "3", "--seed", "4", "--json", "--inference",
               "exact:method=condition", "exact:method=lifted"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    cond, lifted = out["results"]
    assert out["format"] == "gal-ppl-compare-panel" and cond["method"] == "conditioning" == cond["plan"].split()[0]
    assert cond["status"] == "exact" == lifted["status"]
    assert abs(cond["log_likelihood"] - lifted["log_likelihood"]) < 1e-9
    assert cond["cost"] == 2 ** 8 * 64 and not cond["refused"]


def test_compare_one_problem_gets_a_row_per_method(capsys):
    rc = main(["compare", "--family", "relation", "--objects", "5", "--problems", "1", "--inference",
               "exact", "exact:method=condition", "mcsat:proposal=prior"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "relation-5-s0, 5 objects" in text
    table = text.split("relation-5-s0, 5 objects", 1)[1].splitlines()
    assert table[1].split()[:2] == ["strategy", "method"]
    assert any(ln.startswith("exact:method=condition") and " conditioning " in ln and " exact " in ln
               for ln in table)


def test_compare_panel_rejects_a_dataset(capsys):
    assert main(["compare", "--panel", "--family", "relation"]) == 1
    assert "--panel makes its own scene" in capsys.readouterr().err
