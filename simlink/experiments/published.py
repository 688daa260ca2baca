"""The original team's published sums over the three au2011 courses of each cell (SPEC.md).

(planes, field_m) -> (waypoints, conflicts, collisions). These are the numbers we compare
against, never numbers we report as ours.
"""

NO_AVOIDANCE = {
    (4, 500): (165, 25, 3), (4, 1000): (98, 21, 2),
    (8, 500): (215, 34, 9), (8, 1000): (160, 32, 8),
    (16, 500): (244, 96, 21), (16, 1000): (214, 86, 18),
    (32, 500): (279, 247, 45), (32, 1000): (328, 201, 41),
}

THEIR_APF = {
    (4, 500): (249, 6, 0), (4, 1000): (117, 0, 0),
    (8, 500): (427, 22, 0), (8, 1000): (240, 1, 1),
    (16, 500): (533, 49, 11), (16, 1000): (496, 9, 0),
    (32, 500): (698, 206, 30), (32, 1000): (773, 65, 9),
}

CELLS = sorted(NO_AVOIDANCE)
