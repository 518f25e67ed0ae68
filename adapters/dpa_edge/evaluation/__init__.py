"""The evaluation wing, one pipeline from generated motion to scores (``dpa-motion compare``).

Stages, each calling only the ones before it: `protocol` (the layout of a comparison), `metrics` and `classifier`
(the instruments), `calibration` (a model's response for a pace), `config` (a comparison's settings), `generate`
(the methods' motions), `scoring` (their scores), `rows` (the optional rows), `inputs` (the model, data and
instruments of a run), `scorecard` (the paced scorecard), `report` (tables, figures, JSON) and `compare` (the run
and its command line).
"""
