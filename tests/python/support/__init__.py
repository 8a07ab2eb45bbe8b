"""Code the tests use and the package does not ship: an independent numpy simulator
(:mod:`support.refsim`), logs of known effects (:mod:`support.testdata`) and the close-the-loop
robustness matrix built on them (:mod:`support.matrix`, run as ``PYTHONPATH=tests/python
.venv/bin/python -m support.matrix``)."""
