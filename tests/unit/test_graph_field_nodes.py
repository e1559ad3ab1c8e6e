"""The map-error field's node set as an online smoother grows it (gravnav_fg.graph.field_nodes)."""

import numpy as np
import pytest
from scipy import sparse

from gravnav_fg.graph.field_nodes import GrowingField
from gravnav_fg.gravity.error_field import MapErrorField, NodeLattice, precision

LAT0, LON0 = np.radians(30.0), np.radians(120.0)
FIELD = MapErrorField(sigma_mgal=3.0, length_km=2.5, node_spacing_km=1.0)


def lattice():
    return NodeLattice(LAT0, LON0, FIELD.spacing_m)


def point(east_m, north_m):
    north, east = lattice().metres_per_rad
    return LAT0 + north_m / north, LON0 + east_m / east


def grown(path_m, field=FIELD):
    """Grow a field along ``path_m`` (east, north points, m), placing each edge prior at the next
    free slot as a solver would. Returns (the GrowingField, its residual rows, {slot: node} of
    the edge priors still in)."""
    growing, rows, priors, slot = GrowingField(field, lattice()), [], {}, 0
    for t, (e, n) in enumerate(path_m):
        growth = growing.grow(*point(e, n), float(t))
        for s in growth.removed_slots:
            del priors[s]
        rows.extend(growth.rows)
        slots = list(range(slot, slot + len(growth.priors)))
        slot += len(slots)
        growing.placed(growth.priors, slots)
        priors.update(zip(slots, growth.priors))
    return growing, rows, priors


def precision_of(n_nodes, rows, priors, field=FIELD):
    """The precision ((m/s^2)^-2) of the rows and edge priors (dense)."""
    q = sparse.lil_matrix((n_nodes, n_nodes))
    for ids, c in rows:
        q[np.ix_(ids, ids)] += np.outer(c, c)
    for node in priors.values():
        q[node, node] += 1.0 / field.sigma_m_s2**2
    return q.toarray()


def straight_and_back():
    """20 km east at 300 m north, then back west at 2.3 km north (points every 20 m)."""
    east = np.arange(0.0, 20000.0, 20.0)
    return [(e, 300.0) for e in east] + [(e, 2300.0) for e in east[::-1]]


def track_nodes(growing, path_m):
    """Ids of the nodes at the corners of the cells the path crosses."""
    cells = {tuple(c) for e, n in path_m for c in lattice().cell(*point(e, n)).tolist()}
    return [growing.ids[c] for c in cells]


def test_every_node_holds_its_residual_or_an_edge_prior_and_removed_priors_were_placed():
    growing, rows, priors = grown(straight_and_back())
    with_rows = [ids[0] for ids, _ in rows]
    assert len(set(with_rows)) == len(with_rows) == len(growing.complete)
    assert set(with_rows).isdisjoint(priors.values())
    assert set(with_rows) | set(priors.values()) == set(growing.ids.values()) and growing.next_id == len(growing.ids)
    for ids, c in rows:                       # a complete row: the node and its four neighbours
        coordinates = {v: k for k, v in growing.ids.items()}
        centre = np.array(coordinates[ids[0]])
        assert sorted(np.abs(np.array([coordinates[j] for j in ids[1:]]) - centre).sum(axis=1)) == [1, 1, 1, 1]
        assert c[0] == pytest.approx(-c[1] * (FIELD.kappa_h**2 + 4)) and np.all(c[1:] == c[1])


def test_along_the_track_the_grown_field_has_the_target_variance_and_correlation():
    """The node variance at the track is sigma^2 within 3 % (measured 0.4 %), as the batch's
    free-edge construction over the same nodes gives it (within 2 %), and the correlation
    along a lattice axis within 0.07 of the Matern target's (measured 0.05 at 1 km, the
    lattice's own error at h = L / 2.5)."""
    path = straight_and_back()
    growing, rows, priors = grown(path)
    cov = np.linalg.inv(precision_of(growing.next_id, rows, priors))
    track = track_nodes(growing, path)
    sd = np.sqrt(np.diag(cov)) / FIELD.sigma_m_s2
    assert np.all(np.abs(sd[track] - 1.0) < 0.03), (sd[track].min(), sd[track].max())
    nodes = np.array(sorted(growing.ids, key=growing.ids.get))
    batch = np.sqrt(np.diag(np.linalg.inv(precision(nodes, FIELD).toarray()))) / FIELD.sigma_m_s2
    assert np.all(np.abs(sd[track] / batch[track] - 1.0) < 0.02)
    centre = growing.ids[(5, 0)]
    for d in range(1, 6):
        other = growing.ids[(5 + d, 0)]
        rho = cov[centre, other] / np.sqrt(cov[centre, centre] * cov[other, other])
        assert abs(rho - FIELD.correlation(d * FIELD.spacing_m)) < 0.07, (d, rho)


def test_forgotten_nodes_come_back_with_new_ids_and_their_priors_leave_the_slots():
    growing = GrowingField(FIELD, lattice())
    first = growing.grow(*point(0.0, 0.0), 0.0)
    growing.placed(first.priors, range(len(first.priors)))
    second = growing.grow(*point(20000.0, 0.0), 100.0)
    gone = growing.forget(50.0)
    assert sorted(gone.values()) == sorted(first.nodes) and not set(first.nodes) & set(growing.ids.values())
    assert not set(growing.slots) & set(first.priors)
    again = growing.grow(*point(0.0, 0.0), 200.0)
    assert len(again.nodes) == len(first.nodes) and min(again.nodes) > max(second.nodes)
    assert set(again.seen) == set(again.nodes)


def test_reslot_follows_the_solvers_renumbering():
    growing = GrowingField(FIELD, lattice())
    growth = growing.grow(*point(0.0, 0.0), 0.0)
    growing.placed(growth.priors, [10 + 2 * i for i in range(len(growth.priors))])
    growing.reslot({10 + 2 * i: i for i in range(len(growth.priors))})
    assert growing.slots == dict(zip(growth.priors, range(len(growth.priors))))
