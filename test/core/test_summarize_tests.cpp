// scripts/summarize_tests.py, the suite's closing count: each case once. On result files
// written here: a gtest file (a failure, a skip, passes), a rostest's wrapper and its
// binary's rosunit file (the wrapper's passing case not counted again), a failing wrapper
// with no rosunit file (one failure), an unreadable file (one failure).
#include <gtest/gtest.h>

#include <string>

#include "support/test_support.h"

namespace {

std::string summarize(const rcvc_test::fs::path& dir, int* rc) {
  std::string out;
  *rc = rcvc_test::run(std::string(RCVC_PYTHON) + " " + RCVC_SOURCE_DIR +
                           "/scripts/summarize_tests.py " + dir.string(),
                       &out);
  return out;
}

const char* kGtest = R"(<?xml version="1.0" encoding="UTF-8"?>
<testsuites tests="4"><testsuite name="A" tests="4">
<testcase name="one" classname="A"/><testcase name="two" classname="A"/>
<testcase name="three" classname="A"><failure message="x"/></testcase>
<testcase name="four" classname="A"><skipped/></testcase>
</testsuite></testsuites>)";
const char* kRosunit = R"(<?xml version="1.0" encoding="UTF-8"?>
<testsuites tests="3"><testsuite name="N" tests="3">
<testcase name="a" classname="N"/><testcase name="b" classname="N"/><testcase name="c" classname="N"/>
</testsuite></testsuites>)";
const char* kWrapperPass = R"(<?xml version="1.0" encoding="utf-8"?>
<testsuite errors="0" failures="0" tests="1"><testcase classname="rostest.runner.RosTest" name="testn"/></testsuite>)";
const char* kWrapperFail = R"(<?xml version="1.0" encoding="utf-8"?>
<testsuite errors="1" failures="0" tests="1"><testcase classname="rostest.runner.RosTest" name="testm"><error message="crashed"/></testcase></testsuite>)";

}  // namespace

TEST(SummarizeTests, CountsEachCaseOnceAndAFailedLaunchAsAFailure) {
  const auto dir = rcvc_test::fresh_dir("rcvc_summarize");
  rcvc_test::write_bytes(dir / "gtest-a.xml", kGtest);
  rcvc_test::write_bytes(dir / "rosunit-n.xml", kRosunit);
  rcvc_test::write_bytes(dir / "rostest-test_n.xml", kWrapperPass);
  int rc = -1;
  std::string out = summarize(dir, &rc);
  EXPECT_NE(out.find("tests: 5 passed, 1 failed, 1 skipped (and 1 rostest launches"), std::string::npos)
      << out;
  EXPECT_EQ(rc, 1) << out;  // a failed case
  EXPECT_NE(out.find("FAILED  gtest-a.xml: A.three"), std::string::npos) << out;

  rcvc_test::write_bytes(dir / "gtest-a.xml", kRosunit);  // all passing now
  out = summarize(dir, &rc);
  EXPECT_NE(out.find("tests: 6 passed, 0 failed, 0 skipped (and 1 rostest launches"), std::string::npos)
      << out;
  EXPECT_EQ(rc, 0) << out;

  rcvc_test::write_bytes(dir / "rostest-test_m.xml", kWrapperFail);  // no rosunit-m.xml
  rcvc_test::write_bytes(dir / "gtest-broken.xml", "<testsuites><testsuite>");
  out = summarize(dir, &rc);
  EXPECT_NE(out.find("tests: 6 passed, 2 failed, 0 skipped (and 1 rostest launches"), std::string::npos)
      << out;
  EXPECT_NE(out.find("rostest-test_m.xml: rostest.runner.RosTest.testm"), std::string::npos) << out;
  EXPECT_NE(out.find("gtest-broken.xml: unreadable result file"), std::string::npos) << out;
  EXPECT_EQ(rc, 1);
  rcvc_test::fs::remove_all(dir);
}
