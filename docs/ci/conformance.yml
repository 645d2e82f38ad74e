# A CI gate for an implementation of the model: copy to .github/workflows/conformance.yml in
# your project. Each job runs the conformance suite's CI profile on one implementation and fails
# the build on any failed check, error, expected failure that passed, or run that did not
# complete (the exit code is the verdict). The JSON and JUnit reports are kept as artifacts;
# the JUnit file shows each check as a test case in the CI's test view.
name: conformance

on:
  push:
  pull_request:

jobs:
  conform:
    runs-on: ubuntu-latest
    timeout-minutes: 20
    strategy:
      fail-fast: false
      matrix:
        # the built-in adapters; put your own factory here, e.g. mypkg.port:make_adapter
        impl: [reference, torch, torch64]
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with:
          python-version: "3.11"
      - name: Install
        run: |
          python -m pip install --upgrade pip
          python -m pip install --index-url https://download.pytorch.org/whl/cpu torch
          python -m pip install -e .
      - name: Conformance suite (CI profile)
        run: |
          mkdir -p reports
          mmtp conform --impl ${{ matrix.impl }} --profile ci --seed 0 \
            --json reports/conformance-${{ matrix.impl }}.json \
            --junit-xml reports/conformance-${{ matrix.impl }}.xml
      - name: Keep the reports
        if: always()
        uses: actions/upload-artifact@v4
        with:
          name: conformance-${{ matrix.impl }}
          path: reports/
