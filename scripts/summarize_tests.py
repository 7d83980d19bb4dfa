#!/usr/bin/env python3
"""Counts test cases in catkin's result XMLs (gtest and rostest) and prints the
closing line "tests: N passed, N failed, N skipped". catkin_test_results counts a
gtest suite twice (the <testsuites> total and its <testsuite>s), so the cases are
counted here one by one. Exits 1 when a case failed or nothing ran."""
import sys
import xml.etree.ElementTree as ET
from pathlib import Path


def main(folder):
    passed = failed = skipped = 0
    failures = []
    for xml in sorted(Path(folder).glob("*.xml")):
        try:
            root = ET.parse(xml).getroot()
        except ET.ParseError as e:
            failed += 1
            failures.append("%s: unreadable result file (%s)" % (xml.name, e))
            continue
        for case in root.iter("testcase"):
            name = "%s.%s" % (case.get("classname"), case.get("name"))
            if case.find("failure") is not None or case.find("error") is not None:
                failed += 1
                failures.append("%s: %s" % (xml.name, name))
            elif case.find("skipped") is not None or case.get("status") == "notrun":
                skipped += 1
            else:
                passed += 1
    for f in failures:
        print("FAILED  " + f)
    print("tests: %d passed, %d failed, %d skipped" % (passed, failed, skipped))
    return 1 if failed or passed == 0 else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
