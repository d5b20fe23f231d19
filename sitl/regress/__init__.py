"""SITL regression testing against blessed baselines (project issue 27; docs/regression.md): ``vfa-sitl regress``.

The suite file and its runs (``suite``), running them on the campaign machinery (``runner``), the checks
(``compare``), the baseline directory (``baseline``), the report, its plots and JUnit XML (``report``) and
the command (``cli``)."""
