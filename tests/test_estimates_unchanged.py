"""Every backend in every sensor mode gives, to the bit, the estimates recorded before the package's
restructure (tests/estimate_digests.py; the digests are per platform, see there)."""

import pytest

import estimate_digests


def test_every_backend_and_mode_estimates_as_recorded(tmp_path):
    key = estimate_digests.platform_key()
    recorded = estimate_digests.stored()
    if key not in recorded:
        pytest.skip(f"no digests recorded on this platform ({key}); record them with "
                    f"`python tests/estimate_digests.py --record` on a commit known to be right")
    now = estimate_digests.compute(tmp_path)
    expected = recorded[key]
    assert sorted(now) == sorted(expected)
    changed = [case for case in expected if now[case] != expected[case]]
    assert not changed, f"estimates changed: {changed}"
