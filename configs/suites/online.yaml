# Suite 'online': scenario k has seed start + k; its template is drawn from these weights by that seed.
# Seed ranges of the built-in suites are disjoint (tests/test_scenarios.py checks it).
name: online
seeds: [100000, 200000]
templates:
  intersection: 0.4
  roundabout: 0.2
  merge: 0.2
  highway: 0.2
