#include "apps/hsdslam/json_file.h"

#include <fstream>

#include "io/error.h"

namespace hsdslam::app {

void WriteJsonFile(const std::filesystem::path& file, const nlohmann::json& j) {
  if (file.has_parent_path()) std::filesystem::create_directories(file.parent_path());
  std::ofstream out(file);
  if (!out) throw io::IoError(file, "cannot open for writing");
  out << j.dump(2) << "\n";
  out.close();
  if (!out) throw io::IoError(file, "write failed");
}

}  // namespace hsdslam::app
