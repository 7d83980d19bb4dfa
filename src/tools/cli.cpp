#include "rcvc_depth/tools/cli.h"

#include <cstdio>
#include <fstream>
#include <sstream>

namespace rcvc_depth {
namespace cli {
namespace {

template <typename T>
std::function<void(const std::string&)> number_setter(T* p) {
  return [p](const std::string& v) {
    std::istringstream is(v);
    T x{};
    if (!(is >> x) || !(is >> std::ws).eof())
      throw std::invalid_argument("not a number: '" + v + "'");
    *p = x;
  };
}

template <typename T>
std::string number_text(T v) {
  std::ostringstream os;
  os << v;
  return os.str();
}

std::string trim(std::string s, const char* chars = " \t\r") {
  s.erase(0, s.find_first_not_of(chars));
  const size_t e = s.find_last_not_of(chars);
  s.erase(e == std::string::npos ? 0 : e + 1);
  return s;
}

}  // namespace

bool parse_bool(const std::string& v) {
  if (v.empty() || v == "1" || v == "true" || v == "yes") return true;
  if (v == "0" || v == "false" || v == "no") return false;
  throw std::invalid_argument("not true or false: '" + v + "'");
}

Parser::Parser(std::string program, std::string synopsis, std::string about)
    : program_(std::move(program)), synopsis_(std::move(synopsis)), about_(std::move(about)) {}

Parser& Parser::add(Option o) {
  options_.push_back(std::move(o));
  return *this;
}

Parser& Parser::text(const std::string& name, std::string* p, const std::string& help,
                     const std::string& value_name) {
  return add({name, value_name, help, *p, [p](const std::string& v) { *p = v; }});
}

Parser& Parser::number(const std::string& name, int* p, const std::string& help,
                       const std::string& value_name) {
  return add({name, value_name, help, number_text(*p), number_setter(p)});
}
Parser& Parser::number(const std::string& name, int64_t* p, const std::string& help,
                       const std::string& value_name) {
  return add({name, value_name, help, number_text(*p), number_setter(p)});
}
Parser& Parser::number(const std::string& name, uint64_t* p, const std::string& help,
                       const std::string& value_name) {
  return add({name, value_name, help, number_text(*p), number_setter(p)});
}
Parser& Parser::number(const std::string& name, double* p, const std::string& help,
                       const std::string& value_name) {
  return add({name, value_name, help, number_text(*p), number_setter(p)});
}

Parser& Parser::choice(const std::string& name, std::string* p,
                       const std::vector<std::string>& choices, const std::string& help) {
  std::string list;
  for (const auto& c : choices) list += (list.empty() ? "" : "|") + c;
  return add({name, list, help, *p, [p, choices, list](const std::string& v) {
                for (const auto& c : choices) {
                  if (v == c) {
                    *p = v;
                    return;
                  }
                }
                throw std::invalid_argument("must be " + list + ", not '" + v + "'");
              }});
}

Parser& Parser::flag(const std::string& name, bool* p, const std::string& help,
                     bool value_when_set) {
  Option o{name, "", help, "",
           [p, value_when_set](const std::string& v) {
             *p = parse_bool(v) ? value_when_set : !value_when_set;
           }};
  o.flag = true;
  return add(std::move(o));
}

Parser& Parser::custom(const std::string& name, const std::string& value_name,
                       const std::string& help, const std::string& default_text,
                       std::function<void(const std::string&)> set) {
  return add({name, value_name, help, default_text, std::move(set)});
}

Parser& Parser::positional(const std::string& name, std::vector<std::string>* p) {
  positional_ = p;
  positional_name_ = name;
  return *this;
}

Parser& Parser::config_file() {
  config_ = true;
  return *this;
}

Parser& Parser::epilog(const std::string& text) {
  epilog_ = text;
  return *this;
}

const Parser::Option* Parser::find(const std::string& name) const {
  for (const auto& o : options_)
    if (o.name == name) return &o;
  return nullptr;
}

void Parser::set(const std::string& name, const std::string& value, bool from_config) {
  std::string n = name;
  for (auto& c : n) c = c == '_' ? '-' : c;  // YAML keys may use underscores
  const Option* o = find(n);
  if (!o) {
    throw UsageError(from_config ? "unknown option '" + name + "' in the config file"
                                 : "unknown option --" + name);
  }
  try {
    o->set(value);
  } catch (const std::invalid_argument& e) {
    throw UsageError("--" + n + ": " + e.what());
  }
}

void Parser::read_config(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw UsageError("--config: cannot open " + path);
  std::string line;
  int n = 0;
  while (std::getline(in, line)) {
    ++n;
    const auto hash = line.find('#');
    if (hash != std::string::npos) line = line.substr(0, hash);
    if (trim(line).empty()) continue;
    const auto colon = line.find(':');
    if (colon == std::string::npos)
      throw UsageError(path + ":" + std::to_string(n) + ": expected 'name: value'");
    set(trim(line.substr(0, colon)), trim(line.substr(colon + 1), " \t\r\"'"), true);
  }
}

bool Parser::parse_or_throw(int argc, char** argv) {
  if (config_) {  // the config file first, then the command line over it
    for (int i = 1; i < argc; ++i) {
      if (std::string(argv[i]) == "--config") {
        if (i + 1 >= argc) throw UsageError("--config needs a value");
        read_config(argv[i + 1]);
      }
    }
  }
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--help" || a == "-h") {
      std::fputs(help().c_str(), stdout);
      return false;
    }
    if (config_ && a == "--config") {
      ++i;
      continue;
    }
    if (a.size() < 3 || a.rfind("--", 0) != 0) {
      if (positional_ && (a.empty() || a[0] != '-')) {
        positional_->push_back(a);
        continue;
      }
      throw UsageError("unexpected argument '" + a + "'");
    }
    std::string name = a.substr(2), value;
    const size_t eq = name.find('=');
    const bool inline_value = eq != std::string::npos;
    if (inline_value) {
      value = name.substr(eq + 1);
      name = name.substr(0, eq);
    }
    const Option* o = find(name);
    if (!o) throw UsageError("unknown option --" + name);
    if (!o->flag && !inline_value) {
      if (i + 1 >= argc) throw UsageError("--" + name + " needs a value (" + o->value_name + ")");
      value = argv[++i];
    }
    set(name, value);
  }
  return true;
}

int Parser::parse(int argc, char** argv) {
  try {
    return parse_or_throw(argc, argv) ? -1 : 0;
  } catch (const UsageError& e) {
    return usage_error(e.what());
  }
}

int Parser::usage_error(const std::string& message) const {
  std::fprintf(stderr, "%s: %s (see --help)\n", program_.c_str(), message.c_str());
  return 2;
}

std::string Parser::help() const {
  std::ostringstream os;
  os << "usage: " << program_ << " " << synopsis_ << "\n";
  if (!about_.empty()) os << about_ << "\n";
  if (config_) {
    os << "Every option can also be a 'name: value' line of a --config FILE (flags: true);\n"
          "command-line values override the config file.\n";
  }
  os << "\n";
  constexpr size_t kIndent = 28, kWidth = 100;
  for (const auto& o : options_) {
    const std::string left = "  --" + o.name + (o.flag ? "" : " " + o.value_name);
    std::string text = o.help;
    if (!o.flag && !o.default_text.empty()) text += " (default " + o.default_text + ")";
    // The help wrapped at word boundaries into the column after the option.
    std::string line = left.size() + 2 <= kIndent ? left + std::string(kIndent - left.size(), ' ')
                                                  : left + "\n" + std::string(kIndent, ' ');
    size_t col = line.size() - (line.rfind('\n') == std::string::npos ? 0 : line.rfind('\n') + 1);
    std::istringstream words(text);
    std::string w;
    bool first = true;
    while (words >> w) {
      if (!first && col + 1 + w.size() > kWidth) {
        line += "\n" + std::string(kIndent, ' ');
        col = kIndent;
        first = true;
      }
      line += (first ? "" : " ") + w;
      col += (first ? 0 : 1) + w.size();
      first = false;
    }
    os << line << "\n";
  }
  if (config_) os << "  --config FILE               options from a file, as above\n";
  os << "  --help                      this text\n";
  if (!epilog_.empty()) os << "\n" << epilog_ << "\n";
  return os.str();
}

}  // namespace cli
}  // namespace rcvc_depth
