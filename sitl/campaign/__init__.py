"""Campaigns on Dask (project issue 12): the campaign file and its runs (``spec``), running them
(``runner``), their report (``report``) and the ``vfa-sitl campaign`` commands (``cli``)."""
