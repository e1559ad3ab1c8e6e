"""The map-error field's nodes in an online smoother: made around the vehicle as it goes,
forgotten when the smoother has marginalized them.

The batch smoother knows its whole track and carries the Gauss-Markov random field of
:mod:`gravnav_fg.gravity.error_field` over every node near it, each node's residual taken over
the neighbours that exist (a free edge). Online the node set grows at the vehicle's front, and
a residual cannot change once it is in the smoother (the precision s^2 K^T K changes by an
indefinite term when a node gains a neighbour). So here a node's residual goes in once its
neighbourhood is complete (all four lattice neighbours exist),

    r_i = s [(kappa^2 h^2 + 4) e_i - sum_{j ~ i} e_j] ~ N(0, 1),

and until then the node holds an edge prior N(0, sigma^2) of its own, which is removed (from
the smoother, by its factor slot) in the update that adds the residual. Far from the node
set's edge both constructions tend to the infinite lattice's, whose variance sigma^2 the scale
s is set for; along a track, with nodes made within the margin sqrt(8) / kappa, the node
variance is within 3 % of sigma^2 and the correlation within 0.07 of the Matern target
(``tests/unit/test_graph_field_nodes.py``). The edge nodes themselves, out at the margin, are
tighter (about 0.7 sigma), and read by no gravity factor.

A node's timestamp is the last keyframe time at which it lay within the margin. A fixed-lag
smoother marginalizes it ``lag_s`` later, with the poses of that time: the information its
gravity readings gave stays in the smoother's marginal factor, but a place revisited after
that gets fresh nodes, tied to the old ones only through that marginal (a revisit within the
lag, or in the full-history ``isam2`` mode, reads the same nodes again). This module keeps the
node bookkeeping only (ids, residual coefficients, edge-prior slots); :mod:`.modes` makes the
factors.
"""

from dataclasses import dataclass

import numpy as np

#: Lattice offsets of a node's four neighbours.
NEIGHBOURS = ((1, 0), (-1, 0), (0, 1), (0, -1))


@dataclass(frozen=True)
class Growth:
    """What one :meth:`GrowingField.grow` adds.

    Attributes
    ----------
    nodes : list of int
        New node ids (each starts at the prior mean, 0).
    rows : list of (list of int, ndarray)
        Residuals of the nodes whose neighbourhood became complete: node ids (the node first)
        and their coefficients, 1 / (m/s^2).
    priors : list of int
        New nodes that get an edge prior N(0, sigma^2).
    removed_slots : list of int
        Solver factor slots of the edge priors to remove (nodes now holding their residual).
    seen : list of int
        Every node within the margin of the point (its timestamp is refreshed).
    """

    nodes: list
    rows: list
    priors: list
    removed_slots: list
    seen: list


class GrowingField:
    """The node set of a map-error field that an online smoother grows along its track.

    Parameters
    ----------
    error_field : gravnav_fg.gravity.error_field.MapErrorField
    lattice : gravnav_fg.gravity.error_field.NodeLattice

    Attributes
    ----------
    ids : dict
        Lattice coordinates (i, j) -> id of every node not yet forgotten.
    """

    def __init__(self, error_field, lattice):
        self.error_field, self.lattice = error_field, lattice
        scale = error_field.residual_scale
        self.coefficients = np.array([scale * (error_field.kappa_h**2 + 4.0)] + [-scale] * 4)
        self.prior_sigma = error_field.sigma_m_s2
        self.next_id = 0
        self.ids, self.stamp, self.complete, self.slots = {}, {}, set(), {}

    def reset(self):
        """Forget every node (a fresh solver); new nodes get new ids. The containers are
        emptied in place: whoever holds :attr:`ids` sees the new nodes."""
        for held in (self.ids, self.stamp, self.complete, self.slots):
            held.clear()

    def grow(self, lat_rad, lon_rad, t):
        """Make the nodes within the margin of a point that do not exist yet, stamped ``t``
        (s): returns the :class:`Growth`."""
        box = self.lattice.nodes_near(np.atleast_1d(lat_rad), np.atleast_1d(lon_rad), self.error_field.margin_m)
        new, seen = [], []
        for p in map(tuple, box.tolist()):
            n = self.ids.get(p)
            if n is None:
                n, self.next_id = self.next_id, self.next_id + 1
                self.ids[p] = n
                new.append(p)
            self.stamp[n] = t
            seen.append(n)
        near = {(p[0] + di, p[1] + dj) for p in new for di, dj in NEIGHBOURS}
        rows, removed = [], []
        for p in sorted(near.union(new)):
            n = self.ids.get(p)
            if n is None or n in self.complete:
                continue
            around = [self.ids.get((p[0] + di, p[1] + dj)) for di, dj in NEIGHBOURS]
            if None in around:
                continue
            rows.append(([n, *around], self.coefficients))
            self.complete.add(n)
            if n in self.slots:
                removed.append(self.slots.pop(n))
        priors = [self.ids[p] for p in new if self.ids[p] not in self.complete]
        return Growth([self.ids[p] for p in new], rows, priors, removed, seen)

    def placed(self, priors, slots):
        """Record the solver's factor slots of the edge priors just added (``priors`` as in
        :class:`Growth`, ``slots`` in the same order)."""
        self.slots.update(zip(priors, slots))

    def reslot(self, mapping):
        """The solver renumbered its factors (old slot -> new slot)."""
        self.slots = {n: mapping[s] for n, s in self.slots.items()}

    def forget(self, before_t):
        """Drop the nodes last within the margin before ``before_t`` (s): the smoother has
        marginalized them, or is about to. Returns {lattice point: id} of them."""
        gone = {p: n for p, n in self.ids.items() if self.stamp[n] < before_t}
        for p, n in gone.items():
            del self.ids[p], self.stamp[n]
            self.complete.discard(n)
            self.slots.pop(n, None)
        return gone
