"""One module per command of ``org-pyg`` (see :mod:`org_pyg.cli`): ``HELP``,
``add_arguments(parser)`` and ``run(args)``, importing nothing heavy at module level
(the library is imported inside ``run``)."""
