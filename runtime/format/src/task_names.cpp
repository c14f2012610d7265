// The task-name section of a 1.3 config block (file_layout.h, docs/format.md "Task names") and the --task argument
// that accepts a name or an id.
#include <cctype>
#include <unordered_map>

#include "lewam/format/file_layout.h"
#include "lewam/format/weight_file.h"

namespace lewam::format {

Status check_task_names(const std::vector<std::string>& names, uint32_t num_tasks) {
  if (names.size() != num_tasks)
    return Status::error(std::to_string(names.size()) + " task names for a model with num_tasks = " +
                         std::to_string(num_tasks) + " (one name per task id 0.." + std::to_string(num_tasks - 1) +
                         " is needed)");
  std::unordered_map<std::string, size_t> seen;
  for (size_t i = 0; i < names.size(); ++i) {
    const std::string& n = names[i];
    const std::string at = "task " + std::to_string(i) + " name \"" + n + "\": ";
    if (n.empty() || n.size() > kMaxTaskNameBytes)
      return Status::error(at + "must have 1.." + std::to_string(kMaxTaskNameBytes) + " bytes");
    bool digits = true;
    for (unsigned char ch : n) {
      if (ch <= 0x20 || ch >= 0x7f) return Status::error(at + "only printable ASCII without spaces is allowed");
      digits = digits && std::isdigit(ch);
    }
    if (digits) return Status::error(at + "a name of digits only would read as a task id");
    if (auto [it, fresh] = seen.emplace(n, i); !fresh)
      return Status::error(at + "also names task " + std::to_string(it->second));
  }
  return Status::ok();
}

std::vector<uint8_t> encode_task_names(const std::vector<std::string>& names) {
  std::vector<uint8_t> out(4);
  store_u32(out.data(), static_cast<uint32_t>(names.size()));
  for (const std::string& n : names) {
    uint8_t len[2];
    store_u16(len, static_cast<uint16_t>(n.size()));
    out.insert(out.end(), len, len + 2);
    out.insert(out.end(), n.begin(), n.end());
  }
  out.resize((out.size() + 3) / 4 * 4, 0);
  return out;
}

Status decode_task_names(const uint8_t* p, size_t n, uint32_t num_tasks, std::vector<std::string>& names) {
  names.clear();
  if (n < 4) return Status::error("task-name section of " + std::to_string(n) + " bytes: the count alone needs 4");
  const uint32_t count = load_u32(p);
  if (count != num_tasks)
    return Status::error("task-name section lists " + std::to_string(count) + " names, num_tasks = " +
                         std::to_string(num_tasks));
  size_t pos = 4;
  for (uint32_t i = 0; i < count; ++i) {
    if (pos + 2 > n) return Status::error("task-name section ends inside the length of task " + std::to_string(i));
    const size_t len = load_u16(p + pos);
    pos += 2;
    if (len > n - pos)
      return Status::error("task-name section: task " + std::to_string(i) + "'s " + std::to_string(len) +
                           " bytes run past its end");
    names.emplace_back(reinterpret_cast<const char*>(p + pos), len);
    pos += len;
  }
  const size_t padded = (pos + 3) / 4 * 4;
  if (padded != n)
    return Status::error("task-name section is " + std::to_string(n) + " bytes, its names end at " +
                         std::to_string(pos) + " (expected " + std::to_string(padded) + " with padding)");
  for (size_t k = pos; k < n; ++k)
    if (p[k] != 0) return Status::error("task-name section: non-zero padding byte at " + std::to_string(k));
  if (Status s = check_task_names(names, num_tasks); !s) {
    names.clear();
    return s;
  }
  return Status::ok();
}

Result<int> resolve_task(const std::string& arg, const std::vector<std::string>& names, uint32_t num_tasks) {
  using R = Result<int>;
  bool digits = !arg.empty() && arg.size() <= 9;
  for (unsigned char ch : arg) digits = digits && std::isdigit(ch);
  if (digits) {
    const long id = std::stol(arg);
    if (id >= static_cast<long>(num_tasks))
      return R::failure("task " + arg + " is out of range: the model has " + std::to_string(num_tasks) +
                        " tasks (0.." + std::to_string(num_tasks - 1) + ")");
    return R(static_cast<int>(id));
  }
  if (names.empty())
    return R::failure("task \"" + arg + "\": this weight file stores no task names (export it with --tasks "
                      "task_name_to_id.json), so the task must be a numeric id 0.." + std::to_string(num_tasks - 1));
  for (size_t i = 0; i < names.size(); ++i)
    if (names[i] == arg) return R(static_cast<int>(i));
  std::string known;
  for (size_t i = 0; i < names.size(); ++i) known += (i ? ", " : "") + names[i];
  return R::failure("unknown task \"" + arg + "\"; the weight file knows: " + known);
}

}  // namespace lewam::format
