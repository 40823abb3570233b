"""The studies of the papers' claims on our suite (``clapmpc study NAME``): see :mod:`clapmpc.eval.studies.runner`."""
