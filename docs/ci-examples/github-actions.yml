# .github/workflows/sitl-regression.yml: fly the regression suite on every push and pull request and show
# its JUnit report (docs/regression.md, "Wiring it into CI"). Copy it into .github/workflows/.
name: sitl-regression
on: [push, pull_request]
jobs:
  regress:
    runs-on: ubuntu-24.04
    timeout-minutes: 30
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with:
          python-version: "3.11"
      - name: install at the pinned versions
        run: |
          python -m venv .venv
          .venv/bin/pip install -q -c constraints.txt -e '.[test]'
      - name: fly the suite against its committed baseline
        run: .venv/bin/vfa-sitl regress scenarios/regression/suite.toml --out runs/regress --junit runs/regress/junit.xml
      - name: keep the report and the plots of failed runs
        if: always()
        uses: actions/upload-artifact@v4
        with:
          name: sitl-regression
          path: runs/regress/report.*
      - name: plots
        if: failure()
        uses: actions/upload-artifact@v4
        with:
          name: sitl-regression-plots
          path: runs/regress/plots/
      - name: show the JUnit report on the run's page
        if: always()
        uses: mikepenz/action-junit-report@v4
        with:
          report_paths: runs/regress/junit.xml
