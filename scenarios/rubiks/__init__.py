"""The ``rubiks`` scenario: Rubik's-cube regrasp tracking (pre-touch Rubik's cube thesis, ch. 3).

Modules: :mod:`.cube` (face sequences), :mod:`.fsm` (grasps, handovers, regrasps), :mod:`.world` (cell,
cube, true errors, the scan), :mod:`.methods` (baseline, pre-touch reset, iSAM2 and batch graphs),
:mod:`.scenario` (trial, summary, figures; registered as ``rubiks``).  See ``docs/scenarios/rubiks.md``.
"""
