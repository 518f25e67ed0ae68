"""``dpa-motion``'s name, description and one-line help per subcommand: the text both parsers show."""

PROG, DESCRIPTION = "dpa-motion", "Long-range motion transitions with M-DPA."
COMMAND_HELP = {
    "classes": "list the model's classes, one per line",
    "transition": "sample a source-to-target transition and save it",
    "calibrate": "measure the model's response per class pair for a pace (--method calibrated): writes "
                 "calibration.json",
    "compare": "compare the methods with one sampler and the same seeds (options: dpa-motion compare --help)",
    "train": "train a model (options: dpa-motion train --help)",
    "demo": "everyday-to-dance with M-DPA and Sine: video, plots, files, table",
    "view": "write one self-contained HTML page that plays motions side by side",
}
"""Every subcommand's one-line help, in the order ``dpa-motion --help`` lists them."""
