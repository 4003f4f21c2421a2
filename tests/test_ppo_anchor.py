"""benchmarks.ppo_anchor's merge of separate runs (``--combine``): per-seed returns at
the final evaluation or after a given number of updates, and its refusals."""

import json

import numpy as np
import pytest

from benchmarks.ppo_anchor import combine

SHARED = {"task": "brax:reacher", "backend": "mjx", "envs": 2, "horizon": 5, "updates": 4, "env_steps_budget": 40,
          "hidden": [8], "learning_rate": 3e-4, "epochs": 1, "minibatches": 1, "settings": {"seed": 0},
          "device": "cpu"}
STEPS = [0, 20, 40]   # evaluations after 0, 2 and 4 updates of 2 x 5 env steps


def _line(path, name, seeds, curves):
    part = {"finals": [c[-1] for c in curves], "seed_ids": seeds, "eval_steps": STEPS, "eval_returns": curves}
    path.write_text(json.dumps({**SHARED, name: part}) + "\n")
    return str(path)


@pytest.fixture
def parts(tmp_path):
    g = _line(tmp_path / "g.json", "gexplore_white", [0, 1], [[-9.0, -5.0, -2.0], [-9.0, -7.0, -4.0]])
    b0 = _line(tmp_path / "b0.json", "brax_ppo", [0], [[-9.0, -6.0, -3.0]])
    b1 = _line(tmp_path / "b1.json", "brax_ppo", [1], [[-9.0, -4.0, -3.0]])
    return g, b0, b1


def test_combine_judges_the_final_returns_of_every_part(parts):
    out = combine(parts)
    assert out["gexplore_white"]["finals"] == [-2.0, -4.0]
    assert out["brax_ppo"]["finals"] == [-3.0, -3.0]
    assert out["at_updates"] == 4
    np.testing.assert_allclose(out["difference"]["gexplore_minus_brax"], 0.0)


def test_combine_at_updates_judges_the_returns_after_that_many_updates(parts):
    out = combine(parts, updates=2)
    assert out["gexplore_white"]["finals"] == [-5.0, -7.0]
    assert out["brax_ppo"]["finals"] == [-6.0, -4.0]
    assert out["at_updates"] == 2


def test_combine_at_updates_that_are_no_evaluation_point_is_an_error_naming_the_points(parts):
    with pytest.raises(SystemExit, match=r"evaluation points \[0, 2, 4\], got 3"):
        combine(parts, updates=3)


def test_combine_refuses_runs_of_other_settings_and_repeated_seeds(parts, tmp_path):
    g, b0, _ = parts
    other = tmp_path / "other.json"
    other.write_text(json.dumps({**SHARED, "envs": 4, "brax_ppo": {"finals": [1.0], "seed_ids": [5]}}) + "\n")
    with pytest.raises(SystemExit, match="differ in"):
        combine([g, b0, str(other)])
    with pytest.raises(SystemExit, match="repeats seeds"):
        combine([g, b0, b0])


def test_a_setting_left_unset_matches_a_run_that_did_not_record_it(parts, tmp_path):
    g, b0, _ = parts
    later = tmp_path / "later.json"
    line = json.loads(open(b0).read())
    line["settings"] = {**line["settings"], "new_flag": None}
    line["brax_ppo"]["seed_ids"] = [7]
    later.write_text(json.dumps(line) + "\n")
    assert combine([g, b0, str(later)])["seeds"]["brax_ppo"] == 2
