"""``impulsive-gym reproduce``: the seed's figures, the settings they compare, the report."""

import math

import numpy as np
import pytest
from click.testing import CliRunner

from impulsive_gym.envs.rollout import rollout
from impulsive_gym.scripts import reproduce as rp
from impulsive_gym.scripts.main import cli

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduction")
    result = CliRunner().invoke(cli, ["reproduce", "--quick", "--out", str(out)])
    assert result.exit_code == 0, result.output
    return out


def test_quick_run_writes_every_figure_as_a_real_png(quick_run):
    import matplotlib.image

    for name in rp.FIGURES:
        path = quick_run / name
        assert path.read_bytes()[:8] == PNG_MAGIC, name
        image = matplotlib.image.imread(path)
        assert image.shape[0] > 150 and image.shape[1] > 300, name
        pixels = image[..., :3].reshape(-1, 3)
        assert len(np.unique(pixels, axis=0)) > 50, name  # curves, not a blank canvas
        assert np.mean(np.any(pixels < 0.9, axis=1)) > 0.02, name


def test_report_lists_every_figure_and_its_numbers(quick_run):
    text = (quick_run / "REPRODUCTION.md").read_text()
    for name in rp.FIGURES:
        assert f"]({name})" in text
    assert "eq. (38) as printed" in text and "eq. (38) derived anew" in text
    assert text.count("| 7 | thermostat") == 2  # the seed's setting and the corrected one
    assert "--quick" in text


def test_committed_reproduction_is_current(tmp_path):
    """docs/reproduction/REPRODUCTION.md is what the command writes (same seed, same bytes)."""
    from pathlib import Path

    result = CliRunner().invoke(cli, ["reproduce", "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    committed = Path(__file__).parents[1] / "docs" / "reproduction" / "REPRODUCTION.md"
    assert (tmp_path / "REPRODUCTION.md").read_text() == committed.read_text()


def test_out_that_is_a_file_exits_2(tmp_path):
    target = tmp_path / "taken"
    target.write_text("x")
    result = CliRunner().invoke(cli, ["reproduce", "--out", str(target)])
    assert result.exit_code == 2 and "taken" in result.output
    assert target.read_text() == "x"


def test_thermostat_sequence_is_possible_only_with_the_corrected_b():
    for b, possible in ((5.0, False), (6.5, True)):
        _, y = rp.thermostat_record(b, 22.0)
        at = {tj: y[round(tj / rp.DT)] for tj in rp.SEQUENCE[1:]}
        offs, ons = list(rp.SEQUENCE[1::2]), list(rp.SEQUENCE[2::2])
        in_band = all(4.0 <= at[tj] <= 5.0 for tj in offs) and all(
            0.0 <= at[tj] <= 1.0 for tj in ons
        )
        assert in_band is possible
    # closed form: the first heating phase from y(0) = 0
    _, y = rp.thermostat_record(6.5, 4.0)
    k = round(1.0 / rp.DT)
    assert y[k] == pytest.approx(6.5 / 1.3 * (1 - math.exp(-1.3)), rel=1e-12)


def test_eq38_as_printed_is_wrong_and_derived_anew_recovers_a0():
    rec = rollout(
        "impulsive/FrictionPendulum-v0",
        60.0,
        seed=0,
        options={"y0": 0.0},
        input_fn=rp.seed_input,
        dt=rp.DT,
    )
    _, printed = rp.eq38_estimate(rec.t, rec.y_true, rec.u, printed=True)
    _, derived = rp.eq38_estimate(rec.t, rec.y_true, rec.u, printed=False)
    assert derived == pytest.approx(rp.A0_TRUE, rel=1e-3)  # noise-free
    assert abs(printed / rp.A0_TRUE - 1) > 0.2
