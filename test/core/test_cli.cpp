// tools/cli.h, the one option parser of every tool: values, flags, choices, config files,
// positional arguments and the errors; and every rcvc_* tool answering --help, an unknown
// option and a bad value the same way (exit 0 / 2, the option named).
#include <gtest/gtest.h>
#include <unistd.h>

#include <array>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include "rcvc_depth/core/train/trainer.h"
#include "rcvc_depth/tools/cli.h"
#include "support/test_support.h"

namespace cli = rcvc_depth::cli;
namespace fs = std::filesystem;
using rcvc_test::run;

namespace {

// argv from words (argv[0] is the program).
struct Args {
  explicit Args(std::vector<std::string> w) : words(std::move(w)) {
    words.insert(words.begin(), "prog");
    for (auto& x : words) ptrs.push_back(x.data());
  }
  int argc() const { return int(ptrs.size()); }
  char** argv() { return ptrs.data(); }
  std::vector<std::string> words;
  std::vector<char*> ptrs;
};

struct Values {
  std::string name = "x", mode = "auto";
  int n = 3;
  int64_t big = 0;
  uint64_t seed = 1;
  double rate = 0.5;
  bool on = false, keep = true;
  std::vector<std::string> files;
};

cli::Parser parser(Values* v) {
  cli::Parser p("prog", "[options] FILE ...");
  p.text("name", &v->name, "a name")
      .number("n", &v->n, "a count")
      .number("big", &v->big, "a large count")
      .number("seed", &v->seed, "a seed")
      .number("rate", &v->rate, "a rate")
      .choice("mode", &v->mode, {"auto", "on", "off"}, "a mode")
      .flag("on", &v->on, "switch on")
      .flag("no-keep", &v->keep, "do not keep", false)
      .positional("FILE", &v->files)
      .config_file();
  return p;
}

// The UsageError text of parsing `words` ("" when it parses).
std::string error_of(std::vector<std::string> words) {
  Values v;
  cli::Parser p = parser(&v);
  Args a(std::move(words));
  try {
    p.parse_or_throw(a.argc(), a.argv());
  } catch (const cli::UsageError& e) {
    return e.what();
  }
  return "";
}

}  // namespace

TEST(Cli, ValuesFlagsChoicesAndPositionals) {
  Values v;
  cli::Parser p = parser(&v);
  Args a({"--name", "y", "--n", "7", "--big=5000000000", "--seed", "18446744073709551615", "--rate",
          "1e-4", "--mode", "off", "--on", "--no-keep", "a.bag", "b.bag"});
  ASSERT_TRUE(p.parse_or_throw(a.argc(), a.argv()));
  EXPECT_EQ(v.name, "y");
  EXPECT_EQ(v.n, 7);
  EXPECT_EQ(v.big, 5000000000);
  EXPECT_EQ(v.seed, 18446744073709551615ull);
  EXPECT_DOUBLE_EQ(v.rate, 1e-4);
  EXPECT_EQ(v.mode, "off");
  EXPECT_TRUE(v.on);
  EXPECT_FALSE(v.keep);
  EXPECT_EQ(v.files, (std::vector<std::string>{"a.bag", "b.bag"}));
}

TEST(Cli, EveryBadCommandLineNamesTheOption) {
  EXPECT_EQ(error_of({"--nope", "1"}), "unknown option --nope");
  EXPECT_EQ(error_of({"--n"}), "--n needs a value (N)");
  EXPECT_EQ(error_of({"--n", "seven"}), "--n: not a number: 'seven'");
  EXPECT_EQ(error_of({"--n", "7x"}), "--n: not a number: '7x'");
  EXPECT_EQ(error_of({"--rate", ""}), "--rate: not a number: ''");
  EXPECT_EQ(error_of({"--mode", "maybe"}), "--mode: must be auto|on|off, not 'maybe'");
  EXPECT_EQ(error_of({"-x"}), "unexpected argument '-x'");
  EXPECT_EQ(error_of({"--config"}), "--config needs a value");
  EXPECT_EQ(error_of({"--config", "/nonexistent/cfg.yaml"}), "--config: cannot open /nonexistent/cfg.yaml");
  EXPECT_EQ(error_of({"--n", "1", "a.bag"}), "");
}

TEST(Cli, ConfigFileFirstThenTheCommandLineWins) {
  const fs::path cfg = rcvc_test::temp_path("cli.yaml");
  std::ofstream(cfg) << "# a comment\nname: \"from file\"  # trailing\nrate: 0.25\nno_keep: true\n"
                        "on: false\n\nn: 4\n";
  Values v;
  cli::Parser p = parser(&v);
  Args a({"--n", "9", "--config", cfg.string()});
  ASSERT_TRUE(p.parse_or_throw(a.argc(), a.argv()));
  EXPECT_EQ(v.name, "from file");
  EXPECT_DOUBLE_EQ(v.rate, 0.25);
  EXPECT_FALSE(v.keep);  // no_keep: underscores name the same option
  EXPECT_FALSE(v.on);
  EXPECT_EQ(v.n, 9);  // the command line over the file, wherever --config stands
  std::ofstream(cfg) << "bogus: 1\n";
  EXPECT_EQ(error_of({"--config", cfg.string()}), "unknown option 'bogus' in the config file");
  std::ofstream(cfg) << "just words\n";
  EXPECT_NE(error_of({"--config", cfg.string()}).find(":1: expected 'name: value'"), std::string::npos);
  std::ofstream(cfg) << "on: perhaps\n";
  EXPECT_EQ(error_of({"--config", cfg.string()}), "--on: not true or false: 'perhaps'");
  fs::remove(cfg);
}

TEST(Cli, HelpListsEveryOptionWithItsDefault) {
  Values v;
  cli::Parser p = parser(&v);
  const std::string h = p.help();
  EXPECT_EQ(h.rfind("usage: prog [options] FILE ...\n", 0), 0u) << h;
  for (const char* line : {"  --name S", "a name (default x)", "  --n N", "a count (default 3)",
                           "a rate (default 0.5)", "  --mode auto|on|off", "a mode (default auto)",
                           "  --on ", "  --no-keep ", "  --config FILE", "  --help"}) {
    EXPECT_NE(h.find(line), std::string::npos) << line << "\n" << h;
  }
  EXPECT_EQ(h.find("switch on (default"), std::string::npos);  // flags show no default
  size_t widest = 0, start = 0;
  for (size_t end; (end = h.find('\n', start)) != std::string::npos; start = end + 1)
    widest = std::max(widest, end - start);
  EXPECT_LE(widest, 100u) << h;
}

TEST(Cli, TrainPartsAreTrimmedEmptyOnesDroppedAndAnUnknownOneNamed) {
  using rcvc_depth::core::parse_train_parts;
  EXPECT_EQ(parse_train_parts(" encoder, decoder,,pose ,\toffset,"),
            (std::vector<std::string>{"encoder", "decoder", "pose", "offset"}));
  EXPECT_TRUE(parse_train_parts("").empty());
  EXPECT_TRUE(parse_train_parts(" , ").empty());
  try {
    parse_train_parts("encoder, decodr");
    ADD_FAILURE() << "no error for an unknown part";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("'decodr'"), std::string::npos) << e.what();
  }
}

// Every tool: --help exits 0 with its usage line; an unknown option and a bad number exit
// 2 with the option named (issue 19).
TEST(Cli, EveryToolAnswersTheSameWay) {
  const std::vector<std::pair<std::string, std::string>> tools = {
      {"rcvc_info", RCVC_INFO_BIN},   {"rcvc_infer", RCVC_INFER_BIN},
      {"rcvc_eval", RCVC_EVAL_BIN},   {"rcvc_adapt", RCVC_ADAPT_BIN},
      {"rcvc_synth", RCVC_SYNTH_BIN}, {"rcvc_train", RCVC_TRAIN_BIN},
      {"rcvc_bag_extract", RCVC_BAG_EXTRACT_BIN}, {"rcvc_average", RCVC_AVERAGE_BIN}};
  for (const auto& [name, bin] : tools) {
    std::string out;
    EXPECT_EQ(run(bin + " --help", &out), 0) << name << ": " << out;
    EXPECT_EQ(out.rfind("usage: " + name + " ", 0), 0u) << name << ": " << out;
    EXPECT_EQ(run(bin + " --no-such-option 1", &out), 2) << name << ": " << out;
    EXPECT_EQ(out, name + ": unknown option --no-such-option (see --help)\n") << name;
    if (name == "rcvc_average") continue;  // the one tool without a numeric option
    // a numeric option each other tool has
    const std::string opt =
        name == "rcvc_synth" ? "--frames" : name == "rcvc_bag_extract" ? "--every" : "--threads";
    EXPECT_EQ(run(bin + " " + opt + " two", &out), 2) << name << ": " << out;
    EXPECT_EQ(out, name + ": " + opt + ": not a number: 'two' (see --help)\n") << name;
  }
}
