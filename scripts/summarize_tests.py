#!/usr/bin/env python3
"""Counts test cases in catkin's result XMLs (gtest and rostest) and prints the
closing line "tests: N passed, N failed, N skipped". catkin_test_results counts a
gtest suite twice (the <testsuites> total and its <testsuite>s), so the cases are
counted here one by one. A rostest writes two files: rosunit-<name>.xml with the
test binary's own cases, and rostest-<name>.xml with one wrapper case per <test>
of the launch file; a passing wrapper repeats its binary's cases and is not counted
again, a failing one (the binary crashed, timed out or wrote no result) counts as
one failure. Exits 1 when a case failed or nothing ran."""
import sys
import xml.etree.ElementTree as ET
from pathlib import Path


def main(folder):
    passed = failed = skipped = launches = 0
    failures = []
    for xml in sorted(Path(folder).glob("*.xml")):
        try:
            root = ET.parse(xml).getroot()
        except ET.ParseError as e:
            failed += 1
            failures.append("%s: unreadable result file (%s)" % (xml.name, e))
            continue
        wrapper = xml.name.startswith("rostest-")
        for case in root.iter("testcase"):
            name = "%s.%s" % (case.get("classname"), case.get("name"))
            bad = case.find("failure") is not None or case.find("error") is not None
            if wrapper and not bad:
                launches += 1  # its cases are in rosunit-*.xml
                continue
            if bad:
                failed += 1
                failures.append("%s: %s" % (xml.name, name))
            elif case.find("skipped") is not None or case.get("status") == "notrun":
                skipped += 1
            else:
                passed += 1
    for f in failures:
        print("FAILED  " + f)
    print("tests: %d passed, %d failed, %d skipped (and %d rostest launches whose cases "
          "these count)" % (passed, failed, skipped, launches))
    return 1 if failed or passed == 0 else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
