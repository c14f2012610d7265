// A TensorSource over the synthetic checkpoint without the upstream world-model tensors (mask_token,
// query_pos_embed, next_feature_head.*): what an older export, or a checkpoint without the head, gives.
#pragma once

#include <memory>
#include <string>
#include <vector>

#include "lewam/exporter/export.h"

namespace lewam::test {

class WithoutHead final : public lewam::exporter::TensorSource {
 public:
  explicit WithoutHead(std::unique_ptr<lewam::exporter::TensorSource> inner) : inner_(std::move(inner)) {
    for (auto c : {lewam::exporter::Component::predictor, lewam::exporter::Component::encoder})
      for (const auto& t : inner_->list(c))
        if (t.name != "mask_token" && t.name != "query_pos_embed" && t.name.rfind("next_feature_head.", 0) != 0)
          lists_[static_cast<int>(c)].push_back(t);
  }
  const std::vector<lewam::exporter::SourceTensorInfo>& list(lewam::exporter::Component c) const override {
    return lists_[static_cast<int>(c)];
  }
  lewam::Status read_f32(lewam::exporter::Component c, const std::string& n, float* dst, uint64_t count) override {
    return inner_->read_f32(c, n, dst, count);
  }
  std::string describe(lewam::exporter::Component c) const override { return inner_->describe(c); }

 private:
  std::unique_ptr<lewam::exporter::TensorSource> inner_;
  std::vector<lewam::exporter::SourceTensorInfo> lists_[2];
};

}  // namespace lewam::test
