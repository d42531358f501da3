"""Evaluation: the PIAD metrics (``metrics``), a model run over test pairs (``evaluate``, ``eval_result``,
``eval_files``, ``eval_command``: the whole ``iag-eval``), the PIAD-C suite (``corruption_suite``), results
kept and compared (``results``), their charts (``result_charts``) and the studies of one image or one cloud
(``studies``).
"""
