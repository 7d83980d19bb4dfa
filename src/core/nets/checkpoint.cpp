#include "rcvc_depth/core/nets/checkpoint.h"

#include <fcntl.h>
#include <unistd.h>

#include <array>
#include <cerrno>
#include <cstring>
#include <fstream>
#include <iterator>
#include <map>
#include <set>
#include <sstream>

namespace rcvc_depth {
namespace core {
namespace {

constexpr char kMagic[8] = {'R', 'C', 'V', 'C', 'C', 'K', 'P', 'T'};
constexpr char kEndMagic[8] = {'R', 'C', 'V', 'C', 'E', 'N', 'D', '!'};
constexpr uint32_t kVersion = 1;

// CRC-32 with zlib's reflected polynomial 0xEDB88320 (Python: zlib.crc32).
// `crc` continues a running checksum (0 to start).
uint32_t crc32(const char* data, size_t n, uint32_t crc = 0) {
  static const auto table = [] {
    std::array<uint32_t, 256> t{};
    for (uint32_t i = 0; i < 256; ++i) {
      uint32_t c = i;
      for (int k = 0; k < 8; ++k) c = (c & 1) ? 0xEDB88320u ^ (c >> 1) : c >> 1;
      t[i] = c;
    }
    return t;
  }();
  uint32_t c = crc ^ 0xFFFFFFFFu;
  for (size_t i = 0; i < n; ++i)
    c = table[(c ^ static_cast<unsigned char>(data[i])) & 0xFF] ^ (c >> 8);
  return c ^ 0xFFFFFFFFu;
}

uint8_t dtype_code(torch::ScalarType t, const std::string& name) {
  switch (t) {
    case torch::kFloat32:
      return 0;
    case torch::kFloat16:
      return 1;
    case torch::kInt64:
      return 2;
    default:
      throw CheckpointError("checkpoint: tensor '" + name + "' has unsupported dtype");
  }
}

template <typename T>
void put(std::string& buf, T v) {
  buf.append(reinterpret_cast<const char*>(&v), sizeof(T));
}

// Bounds-checked little-endian reader over the file bytes.
class Reader {
 public:
  Reader(const std::string& bytes, size_t end, const std::string& file)
      : bytes_(bytes), end_(end), file_(file) {}

  template <typename T>
  T get(const std::string& what) {
    need(sizeof(T), what);
    T v;
    std::memcpy(&v, bytes_.data() + pos_, sizeof(T));
    pos_ += sizeof(T);
    return v;
  }
  std::string str(size_t n, const std::string& what) {
    need(n, what);
    std::string s = bytes_.substr(pos_, n);
    pos_ += n;
    return s;
  }
  const char* take(size_t n, const std::string& what) {
    need(n, what);
    const char* p = bytes_.data() + pos_;
    pos_ += n;
    return p;
  }
  size_t pos() const { return pos_; }

 private:
  void need(size_t n, const std::string& what) {
    if (n > end_ || pos_ > end_ - n) {
      std::ostringstream os;
      os << file_ << ": truncated: " << what << " needs " << n << " bytes at offset " << pos_
         << ", only " << (end_ - pos_) << " left";
      throw CheckpointError(os.str());
    }
  }
  const std::string& bytes_;
  size_t end_;
  size_t pos_ = 0;
  const std::string& file_;
};

std::string trim(const std::string& s) {
  const auto b = s.find_first_not_of(" \t\r");
  if (b == std::string::npos) return "";
  const auto e = s.find_last_not_of(" \t\r");
  return s.substr(b, e - b + 1);
}

bool parse_bool(const std::string& v, const std::string& key, const std::string& file) {
  if (v == "true" || v == "True" || v == "1") return true;
  if (v == "false" || v == "False" || v == "0") return false;
  throw CheckpointError(file + ": model card: " + key + " must be true or false, got '" + v + "'");
}

template <typename T>
T parse_number(const std::string& v, const std::string& key, const std::string& file) {
  std::istringstream is(v);
  T x;
  if (!(is >> x) || !is.eof()) {
    throw CheckpointError(file + ": model card: " + key + " is not a number: '" + v + "'");
  }
  return x;
}

std::string fmt(double v) {
  std::ostringstream os;
  os.precision(17);
  os << v;
  return os.str();
}

}  // namespace

std::string ModelCard::to_text() const {
  std::ostringstream os;
  os << "format: rcvc-checkpoint\n"
     << "num_layers: " << num_layers << "\n"
     << "height: " << height << "\n"
     << "width: " << width << "\n"
     << "min_depth: " << fmt(min_depth) << "\n"
     << "max_depth: " << fmt(max_depth) << "\n"
     << "metric: " << (metric ? "true" : "false") << "\n"
     << "depth_scale: " << fmt(depth_scale) << "\n";
  if (focal_reference > 0) os << "focal_reference: " << fmt(focal_reference) << "\n";
  os << "trained_on: " << trained_on << "\n"
     << "source: " << source << "\n";
  for (const auto& [k, v] : extra) os << k << ": " << v << "\n";
  return os.str();
}

ModelCard ModelCard::parse(const std::string& text, const std::string& file) {
  ModelCard card;
  std::istringstream is(text);
  std::string line;
  bool format_seen = false;
  while (std::getline(is, line)) {
    if (trim(line).empty() || trim(line)[0] == '#') continue;
    const auto colon = line.find(':');
    if (colon == std::string::npos) {
      throw CheckpointError(file + ": model card: line without ':': '" + line + "'");
    }
    const std::string key = trim(line.substr(0, colon)), value = trim(line.substr(colon + 1));
    if (key == "format") {
      if (value != "rcvc-checkpoint") {
        throw CheckpointError(file + ": model card: format is '" + value +
                              "', expected rcvc-checkpoint");
      }
      format_seen = true;
    } else if (key == "num_layers") {
      card.num_layers = parse_number<int>(value, key, file);
    } else if (key == "height") {
      card.height = parse_number<int>(value, key, file);
    } else if (key == "width") {
      card.width = parse_number<int>(value, key, file);
    } else if (key == "min_depth") {
      card.min_depth = parse_number<double>(value, key, file);
    } else if (key == "max_depth") {
      card.max_depth = parse_number<double>(value, key, file);
    } else if (key == "metric") {
      card.metric = parse_bool(value, key, file);
    } else if (key == "depth_scale") {
      card.depth_scale = parse_number<double>(value, key, file);
    } else if (key == "focal_reference") {
      card.focal_reference = parse_number<double>(value, key, file);
    } else if (key == "trained_on") {
      card.trained_on = value;
    } else if (key == "source") {
      card.source = value;
    } else {
      card.extra[key] = value;
    }
  }
  if (!format_seen) throw CheckpointError(file + ": model card has no 'format: rcvc-checkpoint'");
  card.validate(file);
  return card;
}

void ModelCard::validate(const std::string& file) const {
  if (num_layers != 18 && num_layers != 34 && num_layers != 50) {
    throw CheckpointError(file + ": model card: num_layers must be 18, 34 or 50, got " +
                          std::to_string(num_layers));
  }
  if (height <= 0 || width <= 0 || height % 32 != 0 || width % 32 != 0) {
    throw CheckpointError(file + ": model card: input size " + std::to_string(width) + "x" +
                          std::to_string(height) + " must be positive multiples of 32");
  }
  // The encoder's deepest map is 1/32 of the input; the decoder's reflection padding needs
  // at least 2 pixels there (a 32-pixel side failed inside LibTorch on the first frame).
  if (height < 64 || width < 64) {
    throw CheckpointError(file + ": model card: input size " + std::to_string(width) + "x" +
                          std::to_string(height) +
                          " is too small: at least 64x64 (the decoder pads the 1/32 map)");
  }
  if (!(min_depth > 0 && max_depth > min_depth)) {
    throw CheckpointError(file + ": model card: need 0 < min_depth < max_depth");
  }
  if (!(depth_scale > 0)) throw CheckpointError(file + ": model card: depth_scale must be > 0");
  if (!(focal_reference >= 0 && focal_reference < 100))
    throw CheckpointError(file + ": model card: focal_reference must be >= 0 (fx / width)");
}

void Checkpoint::save(const std::string& target, bool fp16) const {
  card.validate(target);
  // Streamed to the temporary file tensor by tensor (no second copy of the weights in
  // memory), checksummed on the way, fsynced, then renamed over the target.
  const std::string tmp = target + ".tmp." + std::to_string(::getpid());
  const int fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
  if (fd < 0) throw CheckpointError(target + ": cannot write: " + std::strerror(errno));
  uint32_t crc = 0;
  auto fail = [&](const std::string& what) {
    const std::string err = std::strerror(errno);
    ::close(fd);
    ::unlink(tmp.c_str());
    throw CheckpointError(target + ": " + what + ": " + err);
  };
  auto write_all = [&](const char* data, size_t n, bool checksum) {
    if (checksum) crc = crc32(data, n, crc);
    size_t off = 0;
    while (off < n) {
      const ssize_t w = ::write(fd, data + off, n - off);
      if (w < 0) fail("write failed");
      off += static_cast<size_t>(w);
    }
  };
  std::string head(kMagic, sizeof(kMagic));
  put<uint32_t>(head, kVersion);
  const std::string text = card.to_text();
  put<uint32_t>(head, static_cast<uint32_t>(text.size()));
  head += text;
  put<uint32_t>(head, static_cast<uint32_t>(tensors.size()));
  write_all(head.data(), head.size(), true);
  for (const auto& [name, tensor] : tensors) {
    torch::Tensor t = tensor.detach().to(torch::kCPU);
    if (fp16 && t.is_floating_point()) t = t.to(torch::kFloat16);
    if (t.scalar_type() == torch::kFloat64) t = t.to(torch::kFloat32);
    t = t.contiguous();
    std::string h;
    put<uint32_t>(h, static_cast<uint32_t>(name.size()));
    h += name;
    put<uint8_t>(h, dtype_code(t.scalar_type(), name));
    put<uint8_t>(h, static_cast<uint8_t>(t.dim()));
    for (int64_t d : t.sizes()) put<int64_t>(h, d);
    const uint64_t nbytes = t.numel() * t.element_size();
    put<uint64_t>(h, nbytes);
    write_all(h.data(), h.size(), true);
    write_all(static_cast<const char*>(t.data_ptr()), nbytes, true);
  }
  std::string tail;
  put<uint32_t>(tail, crc);
  tail.append(kEndMagic, sizeof(kEndMagic));
  write_all(tail.data(), tail.size(), false);
  if (::fsync(fd) != 0) fail("could not finish writing");
  if (::close(fd) != 0 || ::rename(tmp.c_str(), target.c_str()) != 0) {
    const std::string err = std::strerror(errno);
    ::unlink(tmp.c_str());
    throw CheckpointError(target + ": could not finish writing: " + err);
  }
}

Checkpoint Checkpoint::load(const std::string& file) {
  Checkpoint ckpt = load_tensors(file);
  ckpt.card = ModelCard::parse(ckpt.card_text, file);
  return ckpt;
}

Checkpoint Checkpoint::load_tensors(const std::string& file) {
  std::ifstream in(file, std::ios::binary);
  if (!in) throw CheckpointError(file + ": cannot open model file (missing or unreadable)");
  const std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  const size_t footer = sizeof(uint32_t) + sizeof(kEndMagic);
  if (bytes.size() < sizeof(kMagic) || std::memcmp(bytes.data(), kMagic, sizeof(kMagic)) != 0) {
    throw CheckpointError(file +
                          ": not an rcvc checkpoint (bad magic; a Monodepth2 .pth must be "
                          "converted with scripts/import_monodepth2.py first)");
  }
  if (bytes.size() < sizeof(kMagic) + footer ||
      std::memcmp(bytes.data() + bytes.size() - sizeof(kEndMagic), kEndMagic, sizeof(kEndMagic)) !=
          0) {
    throw CheckpointError(file + ": truncated or corrupt: end marker missing (file is " +
                          std::to_string(bytes.size()) + " bytes)");
  }
  const size_t body = bytes.size() - footer;
  uint32_t stored;
  std::memcpy(&stored, bytes.data() + body, sizeof(stored));
  Reader r(bytes, body, file);
  r.take(sizeof(kMagic), "magic");
  const auto version = r.get<uint32_t>("version");
  if (version != kVersion) {
    throw CheckpointError(file + ": unsupported checkpoint version " + std::to_string(version));
  }
  Checkpoint ckpt;
  ckpt.path = file;
  const auto card_len = r.get<uint32_t>("model card length");
  ckpt.card_text = r.str(card_len, "model card");
  const auto count = r.get<uint32_t>("tensor count");
  for (uint32_t i = 0; i < count; ++i) {
    const auto name_len = r.get<uint32_t>("tensor name length");
    const std::string name = r.str(name_len, "tensor name");
    const auto code = r.get<uint8_t>("dtype of '" + name + "'");
    const auto ndim = r.get<uint8_t>("rank of '" + name + "'");
    std::vector<int64_t> dims;
    int64_t numel = 1;
    for (int d = 0; d < ndim; ++d) {
      dims.push_back(r.get<int64_t>("shape of '" + name + "'"));
      if (dims.back() < 0)
        throw CheckpointError(file + ": tensor '" + name + "' has a negative size");
      numel *= dims.back();
    }
    torch::ScalarType type;
    switch (code) {
      case 0:
        type = torch::kFloat32;
        break;
      case 1:
        type = torch::kFloat16;
        break;
      case 2:
        type = torch::kInt64;
        break;
      default:
        throw CheckpointError(file + ": tensor '" + name + "' has unknown dtype code " +
                              std::to_string(code));
    }
    const auto nbytes = r.get<uint64_t>("byte count of '" + name + "'");
    const uint64_t expected = static_cast<uint64_t>(numel) * torch::elementSize(type);
    if (nbytes != expected) {
      throw CheckpointError(file + ": tensor '" + name + "' declares " + std::to_string(nbytes) +
                            " bytes, its shape needs " + std::to_string(expected));
    }
    const char* data = r.take(nbytes, "data of tensor '" + name + "'");
    torch::Tensor t = torch::empty(dims, torch::TensorOptions().dtype(type));
    std::memcpy(t.data_ptr(), data, nbytes);
    ckpt.tensors.emplace_back(name, t);
  }
  if (r.pos() != body) {
    throw CheckpointError(file + ": corrupt: " + std::to_string(body - r.pos()) +
                          " unexpected bytes after the last tensor");
  }
  if (crc32(bytes.data(), body) != stored) {
    throw CheckpointError(file + ": corrupt: content hash mismatch (CRC-32)");
  }
  return ckpt;
}

bool Checkpoint::has_component(const std::string& component) const {
  const std::string prefix = component + ".";
  for (const auto& kv : tensors) {
    if (kv.first.compare(0, prefix.size(), prefix) == 0) return true;
  }
  return false;
}

const torch::Tensor* Checkpoint::find(const std::string& name) const {
  for (const auto& kv : tensors) {
    if (kv.first == name) return &kv.second;
  }
  return nullptr;
}

void add_module_state(Checkpoint& ckpt, const torch::nn::Module& module,
                      const std::string& component, bool copy) {
  auto add = [&](const std::string& name, const torch::Tensor& t) {
    const torch::Tensor d = t.detach();
    ckpt.tensors.emplace_back(component + "." + name, copy ? d.cpu().clone() : d);
  };
  for (const auto& p : module.named_parameters(true)) add(p.key(), p.value());
  for (const auto& b : module.named_buffers(true)) add(b.key(), b.value());
}

void load_module_state(torch::nn::Module& module, const Checkpoint& ckpt,
                       const std::string& component) {
  const std::string prefix = component + ".";
  std::map<std::string, const torch::Tensor*> stored;
  for (const auto& kv : ckpt.tensors) {
    if (kv.first.compare(0, prefix.size(), prefix) == 0) {
      stored[kv.first.substr(prefix.size())] = &kv.second;
    }
  }
  if (stored.empty()) {
    throw CheckpointError(ckpt.path + ": has no '" + component + "' network");
  }
  std::vector<std::pair<std::string, torch::Tensor>> targets;
  for (const auto& p : module.named_parameters(true)) targets.emplace_back(p.key(), p.value());
  for (const auto& b : module.named_buffers(true)) targets.emplace_back(b.key(), b.value());

  std::vector<std::string> missing, mismatched;
  std::set<std::string> used;
  for (const auto& [name, target] : targets) {
    auto it = stored.find(name);
    if (it == stored.end()) {
      missing.push_back(name);
      continue;
    }
    used.insert(name);
    if (it->second->sizes() != target.sizes()) {
      std::ostringstream os;
      os << name << " (expected " << target.sizes() << ", file has " << it->second->sizes() << ")";
      mismatched.push_back(os.str());
    }
  }
  std::vector<std::string> unexpected;
  for (const auto& kv : stored) {
    if (!used.count(kv.first)) unexpected.push_back(kv.first);
  }
  if (!missing.empty() || !mismatched.empty() || !unexpected.empty()) {
    auto list = [](const std::vector<std::string>& v) {
      std::string s;
      for (size_t i = 0; i < v.size() && i < 8; ++i) s += (i ? ", " : "") + v[i];
      if (v.size() > 8) s += ", ... (" + std::to_string(v.size()) + " in all)";
      return s;
    };
    std::string msg = ckpt.path + ": '" + component +
                      "' network does not match the architecture (num_layers " +
                      std::to_string(ckpt.card.num_layers) + ")";
    if (!mismatched.empty()) msg += "; shape mismatch: " + list(mismatched);
    if (!missing.empty()) msg += "; missing: " + list(missing);
    if (!unexpected.empty()) msg += "; unexpected: " + list(unexpected);
    throw CheckpointError(msg);
  }
  torch::NoGradGuard no_grad;
  for (auto& [name, target] : targets) target.copy_(*stored.at(name));
}

Checkpoint average_checkpoints(const std::vector<Checkpoint>& inputs) {
  if (inputs.empty()) throw CheckpointError("average_checkpoints: no checkpoint given");
  const Checkpoint& last = inputs.back();
  std::map<std::string, torch::Tensor> sum;  // name -> float64 sum (or the last's own tensor)
  for (const auto& [name, t] : last.tensors) {
    sum[name] = t.is_floating_point() ? torch::zeros_like(t, torch::kFloat64) : t.clone();
  }
  std::string from;
  for (const Checkpoint& c : inputs) {
    auto differs = [&](const std::string& what) {
      return CheckpointError(c.path + ": cannot be averaged with " + last.path + ": " + what);
    };
    if (c.tensors.size() != last.tensors.size())
      throw differs(std::to_string(c.tensors.size()) + " tensors against " +
                    std::to_string(last.tensors.size()));
    for (const auto& [name, t] : c.tensors) {
      const auto it = sum.find(name);
      if (it == sum.end()) throw differs("'" + name + "' is not in both");
      const torch::Tensor* ref = last.find(name);
      if (t.sizes() != ref->sizes() || t.scalar_type() != ref->scalar_type()) {
        std::ostringstream os;
        os << "'" << name << "' is " << t.sizes() << " " << t.scalar_type() << " against "
           << ref->sizes() << " " << ref->scalar_type();
        throw differs(os.str());
      }
      if (t.is_floating_point()) it->second.add_(t.to(torch::kFloat64));
    }
    from += (from.empty() ? "" : " ") + c.path;
  }
  Checkpoint out;
  out.card = last.card;
  out.card.extra["averaged_from"] = from;
  out.path = last.path;
  const double n = double(inputs.size());
  for (const auto& [name, t] : last.tensors) {
    const torch::Tensor& s = sum.at(name);
    out.tensors.emplace_back(name, t.is_floating_point() ? (s / n).to(t.scalar_type()) : s);
  }
  return out;
}

}  // namespace core
}  // namespace rcvc_depth
