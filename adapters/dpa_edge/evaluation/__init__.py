"""The evaluation wing, one pipeline from generated motion to scores (``dpa-motion compare``).

Stages, each calling only the ones before it: `protocol` (the layout of a comparison), `metrics` (FID, diversity,
the motion features), `classifier` (the motion classifier), `curves` (its target probability along a sequence),
`instruments` (the shipped classifiers and a model's own, cached), `calibration` (a model's response for a pace),
`config` (a comparison's settings), `generate` (the methods' motions), `scoring` (their scores), `rows` (the
optional rows), `inputs` (the model, data and instruments of a run), `scorecard` (the paced scorecard), `report`
(tables, figures, JSON) and `compare` (the run and its command line).
"""
