# A conformance gate for your own implementation of the model, in your own repository: copy
# this file to .github/workflows/conformance.yml. It installs mmtp's conformance suite
# (mmtp[conformance]: NumPy, SciPy, hypothesis; no torch) beside your package, runs the
# suite's CI profile on your adapter, and fails the job on any failed check, error, expected
# failure that passed, run that did not complete, or report that was not written (the exit
# code is the verdict). The JSON and JUnit XML reports are kept as artifacts; the JUnit file
# shows each check as a test case in the CI's test view.
#
# Edit the two variables under `env:`, and the matrix if you have several adapters:
#   MMTP   where pip finds mmtp, with the conformance extra: a version on your index
#          ("mmtp[conformance]==0.1.0"), a wheel you keep ("mmtp[conformance] @ https://.../mmtp-0.1.0-py3-none-any.whl"),
#          or a Git checkout ("mmtp[conformance] @ git+https://HOST/OWNER/mmtp@TAG")
#   impl   your adapter factory, package.module:function (see docs/porting.md in mmtp)
name: conformance

on:
  push:
  pull_request:

env:
  MMTP: "mmtp[conformance]"

jobs:
  conform:
    runs-on: ubuntu-latest
    timeout-minutes: 20
    strategy:
      fail-fast: false
      matrix:
        # your adapters: each entry is package.module:factory (a factory takes the configuration)
        impl: ["mypkg.conformance_adapter:make_adapter"]
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with:
          python-version: "3.11"
      - name: Install mmtp's conformance suite and this package
        run: |
          python -m pip install "$MMTP"
          python -m pip install .
      - name: Conformance suite (CI profile)
        run: |
          mkdir -p reports
          name=$(echo "${{ matrix.impl }}" | tr ':.' '--')
          mmtp conform --impl "${{ matrix.impl }}" --profile ci --seed 0 --quiet \
            --json "reports/conformance-$name.json" --junit-xml "reports/conformance-$name.xml"
          test -s "reports/conformance-$name.xml"
      - name: Keep the reports
        if: always()
        uses: actions/upload-artifact@v4
        with:
          name: conformance-reports-${{ strategy.job-index }}
          path: reports/
