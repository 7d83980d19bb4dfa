// One command-line parser for every rcvc_* tool: an option table from which --help is
// generated, the same errors for an unknown option, a missing value or a bad one (exit 2,
// the option named), and optional "name: value" YAML-style config files (--config FILE;
// the command line wins). No LibTorch here.
#pragma once

#include <cstdint>
#include <functional>
#include <stdexcept>
#include <string>
#include <vector>

namespace rcvc_depth {
namespace cli {

// A bad command line; the message names the option.
class UsageError : public std::invalid_argument {
 public:
  using std::invalid_argument::invalid_argument;
};

class Parser {
 public:
  // program: "rcvc_eval"; synopsis: "(--model FILE | --constant) --data ROOT [options]";
  // about: one or two lines printed under the usage line.
  Parser(std::string program, std::string synopsis, std::string about = "");

  // Options. The current value of *p is the default --help shows.
  Parser& text(const std::string& name, std::string* p, const std::string& help,
               const std::string& value_name = "S");
  Parser& number(const std::string& name, int* p, const std::string& help,
                 const std::string& value_name = "N");
  Parser& number(const std::string& name, int64_t* p, const std::string& help,
                 const std::string& value_name = "N");
  Parser& number(const std::string& name, uint64_t* p, const std::string& help,
                 const std::string& value_name = "N");
  Parser& number(const std::string& name, double* p, const std::string& help,
                 const std::string& value_name = "X");
  // One of `choices`; anything else is a UsageError naming them.
  Parser& choice(const std::string& name, std::string* p, const std::vector<std::string>& choices,
                 const std::string& help);
  // A flag takes no value on the command line (in a config file: true / false);
  // given, it sets *p = value_when_set.
  Parser& flag(const std::string& name, bool* p, const std::string& help,
               bool value_when_set = true);
  // Anything else: set(value) may throw std::invalid_argument, reported with the name.
  Parser& custom(const std::string& name, const std::string& value_name, const std::string& help,
                 const std::string& default_text, std::function<void(const std::string&)> set);
  // Arguments that are not options go here (otherwise they are an error).
  Parser& positional(const std::string& name, std::vector<std::string>* p);
  // --config FILE: "name: value" lines ('#' comments), read before the command line.
  Parser& config_file();
  // Text printed after the options.
  Parser& epilog(const std::string& text);

  // -1: go on; 0: --help was printed (exit 0); 2: a usage error was printed to stderr
  // (exit 2).
  int parse(int argc, char** argv);
  // Throws UsageError instead of printing; false when --help was asked for (printed).
  bool parse_or_throw(int argc, char** argv);
  // Sets one option by name, as from the command line or a config file.
  void set(const std::string& name, const std::string& value, bool from_config = false);
  void read_config(const std::string& path);

  // Prints "<program>: <message> (see --help)" to stderr and returns 2, the exit code of
  // every usage error (also those a tool finds after parsing).
  int usage_error(const std::string& message) const;

  std::string help() const;
  const std::string& program() const { return program_; }

 private:
  struct Option {
    std::string name, value_name, help, default_text;
    std::function<void(const std::string&)> set;
    bool flag = false;
  };
  Parser& add(Option o);
  const Option* find(const std::string& name) const;

  std::string program_, synopsis_, about_, epilog_;
  std::vector<Option> options_;
  std::vector<std::string>* positional_ = nullptr;
  std::string positional_name_;
  bool config_ = false;
};

// "1", "true", "yes" (and "" for a bare flag) are true; "0", "false", "no" false;
// anything else throws std::invalid_argument.
bool parse_bool(const std::string& value);

}  // namespace cli
}  // namespace rcvc_depth
