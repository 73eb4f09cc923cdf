"""Duplicate detections collapse into one request (window and radius)."""

from __future__ import annotations

from companion.cd.dedup import Deduplicator
from missions.geodesy import destination_deg

LAT, LON = 39.7596, -121.6219


def test_the_same_spot_twice_within_the_window_is_one_person() -> None:
    d = Deduplicator(radius_m=5.0, window_s=120.0)
    assert d.check_and_add(r_id="a", t_d_s=1000.0, lat_deg=LAT, lon_deg=LON) is None
    lat2, lon2 = destination_deg(LAT, LON, bearing_deg=45.0, distance_m=3.0)
    assert d.check_and_add(r_id="b", t_d_s=1060.0, lat_deg=lat2, lon_deg=lon2) == "a"


def test_farther_than_the_radius_or_later_than_the_window_is_a_new_person() -> None:
    d = Deduplicator(radius_m=5.0, window_s=120.0)
    assert d.check_and_add(r_id="a", t_d_s=1000.0, lat_deg=LAT, lon_deg=LON) is None
    lat2, lon2 = destination_deg(LAT, LON, bearing_deg=90.0, distance_m=10.0)  # an SD's next frame
    assert d.check_and_add(r_id="b", t_d_s=1002.0, lat_deg=lat2, lon_deg=lon2) is None
    assert (
        d.check_and_add(r_id="c", t_d_s=1200.0, lat_deg=LAT, lon_deg=LON) is None
    )  # window passed


def test_a_retried_submit_maps_to_its_first_request() -> None:
    d = Deduplicator(radius_m=0.0, window_s=60.0)
    assert (
        d.check_and_add(r_id="a", t_d_s=1.0, lat_deg=LAT, lon_deg=LON, detection_id="sd0-17")
        is None
    )
    assert (
        d.check_and_add(r_id="b", t_d_s=1.0, lat_deg=LAT + 0.01, lon_deg=LON, detection_id="sd0-17")
        == "a"
    )


def test_neighbours_across_a_grid_cell_border_are_found() -> None:
    d = Deduplicator(radius_m=5.0, window_s=120.0)
    # Points 4 m apart on either side of many cell borders: every pair must match.
    for i in range(50):
        lat, lon = destination_deg(LAT, LON, bearing_deg=0.0, distance_m=i * 37.3)
        assert d.check_and_add(r_id=f"p{i}", t_d_s=float(i), lat_deg=lat, lon_deg=lon) is None
        lat2, lon2 = destination_deg(lat, lon, bearing_deg=30.0 * i, distance_m=4.0)
        assert d.check_and_add(r_id=f"q{i}", t_d_s=float(i), lat_deg=lat2, lon_deg=lon2) == f"p{i}"


def test_a_person_merged_once_is_found_again_from_where_they_were_seen() -> None:
    """Two SDs 1 m apart project the same two people 4.5 m apart: all map to one request."""
    d = Deduplicator(radius_m=5.0, window_s=120.0)
    b = destination_deg(LAT, LON, bearing_deg=90.0, distance_m=4.5)
    assert d.check_and_add(r_id="a", t_d_s=10.0, lat_deg=LAT, lon_deg=LON) is None
    assert d.check_and_add(r_id="b", t_d_s=10.0, lat_deg=b[0], lon_deg=b[1]) == "a"
    # The second drone's view of the second person: 5.5 m from the first, 1 m from itself.
    b2 = destination_deg(*b, bearing_deg=90.0, distance_m=1.0)
    assert d.check_and_add(r_id="c", t_d_s=11.0, lat_deg=b2[0], lon_deg=b2[1]) == "a"


def test_a_forgotten_request_is_new_again_and_its_expiry_still_works() -> None:
    """A request the CD could not store is forgotten: its resend is taken, not merged."""
    d = Deduplicator(radius_m=5.0, window_s=120.0)
    assert (
        d.check_and_add(r_id="a", t_d_s=1000.0, lat_deg=LAT, lon_deg=LON, detection_id="x") is None
    )
    assert d.check_and_add(r_id="k", t_d_s=1001.0, lat_deg=LAT + 0.01, lon_deg=LON) is None
    d.forget("a")
    assert (
        d.check_and_add(r_id="a2", t_d_s=1010.0, lat_deg=LAT, lon_deg=LON, detection_id="x") is None
    )
    assert d.check_and_add(r_id="b", t_d_s=1020.0, lat_deg=LAT, lon_deg=LON) == "a2"
    # the others are kept, and expiring past all of them raises nothing
    assert d.check_and_add(r_id="k2", t_d_s=1030.0, lat_deg=LAT + 0.01, lon_deg=LON) == "k"
    assert d.check_and_add(r_id="z", t_d_s=5000.0, lat_deg=LAT, lon_deg=LON) is None
