"""
Reference points received on ``reference_trajectory``, by absolute stamp.

Shared by the controller node, which takes the reference at each pose's stamp, and the loop's
recorder, which recomputes the controller's signals from the bag: exactly when a point has that
stamp, otherwise interpolated linearly between the two points around it.
"""

import bisect

from ofc_robot.controller import ReferenceSample
from ofc_robot.transform import unwrap_angle

# How long a reference point is kept after the last pose that could use it.
REFERENCE_MEMORY_NS = 2_000_000_000


class ReferenceBuffer:
    """Reference points by absolute stamp, as decoded (the yaw wrapped, as on the wire)."""

    def __init__(self):
        self.start_ns = None
        self.stamps = []
        self.points = {}

    def add(self, start_ns, times_ns, samples):
        """Add decoded points; a new reference start time replaces everything."""
        if start_ns != self.start_ns:
            self.start_ns, self.stamps, self.points = start_ns, [], {}
        for time_ns, sample in zip(times_ns, samples):
            stamp = start_ns + time_ns
            if stamp not in self.points:
                bisect.insort(self.stamps, stamp)
            self.points[stamp] = (time_ns, sample)

    def forget_before(self, stamp_ns):
        """Drop the points that no later pose can need."""
        cut = bisect.bisect_left(self.stamps, stamp_ns - REFERENCE_MEMORY_NS)
        for stamp in self.stamps[:cut]:
            del self.points[stamp]
        del self.stamps[:cut]

    def at(self, stamp_ns):
        """
        Return ``(t, sample)`` at an absolute stamp, or ``None`` outside the known points.

        ``t`` is the reference time [s]; the sample's yaw is the wire's, wrapped (between two
        points it turns the short way, from the first point's branch).
        """
        if stamp_ns in self.points:
            time_ns, sample = self.points[stamp_ns]
            return time_ns / 1e9, sample
        index = bisect.bisect_left(self.stamps, stamp_ns)
        if index == 0 or index == len(self.stamps):
            return None
        low, high = self.stamps[index - 1], self.stamps[index]
        weight = (stamp_ns - low) / (high - low)
        (t_low, a), (_, b) = self.points[low], self.points[high]
        values = [x + weight * (y - x) for x, y in zip(a, b)]
        values[2] = a.phi_d + weight * (unwrap_angle(a.phi_d, b.phi_d) - a.phi_d)
        return (t_low + weight * (high - low)) / 1e9, ReferenceSample(*values)
