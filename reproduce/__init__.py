"""``footlab reproduce``: the paper checked claim by claim, its figures regenerated, one report.

One module per part of the paper, each a set of ``claim_*`` functions returning a ``Claim``
(``claim``: what a claim is, its verdicts and the helpers they share):

- ``sec2_model``: Sec. II, the model and its gain structure (Eqs. 4-8, |I1| << |I2|);
- ``sec3_cases``: Sec. III, the four cases on the linear model (Fig. 2) and Eq. 9;
- ``sec4_robot``: Sec. IV, the robot's gains of Eq. 10;
- ``sec5_discussion``: Sec. V, Eqs. 11-13 and three collinear feet;
- ``mujoco_claims``: the claims checked on the MuJoCo biped (Fig. 3, Eq. 10, Fig. 5);
- ``robustness``: beyond the paper, what each case survives on the biped;
- ``compute``: all of it, once (``compute()``, ``Reproduction.results()``);
- ``figures``: fig2.png, fig3.png, sweep.png, robustness.png (matplotlib, headless);
- ``report``: report.md, a self-contained report.html and results.json, written atomically.

This package is numerics and files only; ``server/reproduction.py`` serves the report. This
module itself imports nothing heavy: the web server reads its constants.
"""

DEFAULT_OUT = "reproduction"  # directory `footlab reproduce` writes to, relative to the cwd
FIGURES = ("fig2.png", "fig3.png", "sweep.png", "robustness.png")
RESULTS = "results.json"  # written last: the report is complete once it is there
FILES = (*FIGURES, "report.md", "report.html", RESULTS)
STATUS = ".reproduce-status.json"  # what a running `footlab reproduce` is doing (removed at the end)
