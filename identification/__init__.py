"""Identification: SCM test signal, the paper's pre-processor and compression, estimators (oe, paper, scm), identify mode; diagnosis/ beside it."""
