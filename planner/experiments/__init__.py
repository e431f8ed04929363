"""The experiment harness (``riskmppi experiment``): specs and runs (``spec``), serial and Ray
execution (``pool``), and the generated report (``report``)."""
