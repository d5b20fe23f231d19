# .gitlab-ci.yml job: fly the regression suite; GitLab shows the JUnit report in the merge request
# (docs/regression.md, "Wiring it into CI").
sitl-regression:
  image: python:3.11-slim
  timeout: 30m
  script:
    - python -m venv .venv
    - .venv/bin/pip install -q -c constraints.txt -e '.[test]'
    - .venv/bin/vfa-sitl regress scenarios/regression/suite.toml --out runs/regress --junit runs/regress/junit.xml
  artifacts:
    when: always
    paths:
      - runs/regress/report.md
      - runs/regress/report.json
      - runs/regress/plots/
    reports:
      junit: runs/regress/junit.xml
