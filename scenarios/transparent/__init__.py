"""The ``transparent`` scenario: SilRef's silhouette + tactile / supporting-surface pose refinement.

:mod:`.config` (every free choice a field), :mod:`.world` (one trial's scene, images, contacts and the
nine noisy starts), :mod:`.methods` (the depth ICP baseline, SilRef as published, the factor graph),
:mod:`.scenario` (trial, ADD-S summary, figures; registered as ``transparent``).
"""
