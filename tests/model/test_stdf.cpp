// STDF embedding against the golden stdf_out of every case (fed the golden single-pass input).
#include "golden_support.hpp"
#include "premamba/stdf.hpp"

using namespace premamba;
using namespace premamba::testing;

TEST(StdfGolden, MatchesTheOfficialEmbedding) {
  torch::NoGradGuard no_grad;
  StdfEmbedding stdf(16);
  load_into(*stdf, synthetic_checkpoint(), "backbone.embedding.");
  stdf->eval();
  for (const auto& c : golden_cases()) {
    SCOPED_TRACE(c);
    const auto in = golden_arrays(c, "single_in");
    const auto s0 = golden_arrays(c, "single_stage0");
    const torch::Tensor order = in.at("serialized_order")[0].to(torch::kInt64);
    const torch::Tensor out =
        stdf->forward(in.at("feat"), order, in.at("offset").to(torch::kInt64));
    EXPECT_TRUE(all_close(out, s0.at("stdf_out")));
  }
}

TEST(Checkpoint, StrictLoadingListsWhatDoesNotFit) {
  StdfEmbedding wide(32);  // every weight mis-shaped
  try {
    load_into(*wide, synthetic_checkpoint(), "backbone.embedding.");
    FAIL() << "expected an error";
  } catch (const std::invalid_argument& e) {
    const std::string m = e.what();
    EXPECT_NE(m.find("mis-shaped"), std::string::npos) << m;
    EXPECT_NE(m.find("backbone.embedding.stem.0.weight (checkpoint [16, 4, 3], model [32, 4, 3])"),
              std::string::npos)
        << m;
  }
  StdfEmbedding doubled(16);
  doubled->to(torch::kFloat64);  // checkpoint tensors are float32
  try {
    load_into(*doubled, synthetic_checkpoint(), "backbone.embedding.");
    FAIL() << "expected an error";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("of the wrong dtype"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("checkpoint Float, model Double"), std::string::npos)
        << e.what();
  }
  StdfEmbedding ok(16);
  try {
    load_into(*ok, synthetic_checkpoint(),
              "backbone.");  // everything else of the backbone is unexpected
    FAIL() << "expected an error";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("missing 10"), std::string::npos) << e.what();
  }
}
