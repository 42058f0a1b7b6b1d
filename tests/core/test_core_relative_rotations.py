"""RelativeRotations.subset: the rows of a mask, without a copy when it keeps them all or one
run of consecutive rows."""

import numpy as np

from diacube.relative_rotations import RelativeRotations


def _rotations(m: int) -> RelativeRotations:
    rng = np.random.default_rng(0)
    return RelativeRotations(
        t_ref_s=np.arange(m, dtype=float),
        t_test_s=np.arange(m, dtype=float) + 0.1,
        theta_meas_c=rng.normal(size=(m, 3)),
        cov_c_rad2=np.broadcast_to(np.eye(3), (m, 3, 3)).copy(),
        confidence=rng.uniform(size=m),
        accepted=np.ones(m, bool),
        reason=("",) * m,
        components={"texture": rng.uniform(size=m)},
    )


def test_subset_of_every_row_is_the_measurements_themselves():
    rot = _rotations(6)
    assert rot.subset(np.ones(6, bool)) is rot


def test_subset_takes_the_masked_rows():
    rot = _rotations(6)
    mask = np.array([True, False, True, True, False, True])
    sub = rot.subset(mask)
    assert len(sub) == 4
    for name in ("t_ref_s", "t_test_s", "theta_meas_c", "cov_c_rad2", "confidence", "accepted"):
        np.testing.assert_array_equal(getattr(sub, name), getattr(rot, name)[mask], err_msg=name)
    np.testing.assert_array_equal(sub.components["texture"], rot.components["texture"][mask])
    assert len(sub.reason) == 4
    assert not np.shares_memory(sub.cov_c_rad2, rot.cov_c_rad2)


def test_subset_of_consecutive_rows_is_views_of_them():
    rot = _rotations(8)
    for mask in ([False, False, True, True, True, True, True, True], [True] * 5 + [False] * 3):
        mask = np.array(mask)
        sub = rot.subset(mask)
        for name in ("t_ref_s", "t_test_s", "theta_meas_c", "cov_c_rad2", "confidence", "accepted"):
            np.testing.assert_array_equal(
                getattr(sub, name), getattr(rot, name)[mask], err_msg=name
            )
            assert np.shares_memory(getattr(sub, name), getattr(rot, name)), name
        assert sub.reason == tuple(np.array(rot.reason)[mask])
        np.testing.assert_array_equal(sub.components["texture"], rot.components["texture"][mask])
    assert len(rot.subset(np.zeros(8, bool))) == 0
