// Trainer::save / load: the official checkpoint layout (pointcept hooks/misc.py CheckpointSaver:
// epoch, state_dict with "module." keys, optimizer, scheduler, best_metric_value) written with
// PyTorch's own state_dict layouts for AdamW and OneCycleLR, plus "premamba" resume data.
#include <stdexcept>

#include "premamba/checkpoint.hpp"
#include "premamba/pickle_value.hpp"
#include "premamba/train.hpp"

namespace premamba {

namespace pk = pickle;

namespace {

std::string state_key(const torch::Tensor& p) {
  // LibTorch's Optimizer keys per-parameter state by the TensorImpl address (optimizer.h).
  return c10::guts::to_string(p.unsafeGetTensorImpl());
}

}  // namespace

void Trainer::save(const std::string& path, int64_t epoch, double best,
                   const EpochProgress& partial) const {
  TrainingCheckpoint ck;
  ck.epoch = epoch;
  ck.state_dict = state_dict_of(*model_);
  ck.best_metric_value = best;
  // AdamW.state_dict(): parameters numbered across groups in order.
  const int64_t s = std::max<int64_t>(0, std::min(global_step_, schedule_.total_steps() - 1));
  auto state = pk::dict();
  auto groups = pk::list();
  int64_t index = 0;
  auto& opt_state = const_cast<torch::optim::AdamW&>(*optim_).state();
  for (size_t g = 0; g < optim_->param_groups().size(); ++g) {
    const auto& group = optim_->param_groups()[g];
    const auto& o = static_cast<const torch::optim::AdamWOptions&>(group.options());
    auto params = pk::list();
    for (const torch::Tensor& p : group.params()) {
      const auto it = opt_state.find(state_key(p));
      if (it != opt_state.end()) {
        const auto& st = static_cast<const torch::optim::AdamWParamState&>(*it->second);
        auto entry = pk::dict();
        entry->set("step", pk::tensor(torch::tensor(double(st.step()), torch::kFloat32)));
        entry->set("exp_avg", pk::tensor(st.exp_avg()));
        entry->set("exp_avg_sq", pk::tensor(st.exp_avg_sq()));
        state->set(pk::integer(index), entry);
      }
      params->push_back(pk::integer(index++));
    }
    auto d = pk::dict();
    d->set("lr", pk::real(o.lr()));
    d->set("betas",
           pk::tuple({pk::real(std::get<0>(o.betas())), pk::real(std::get<1>(o.betas()))}));
    d->set("eps", pk::real(o.eps()));
    d->set("weight_decay", pk::real(o.weight_decay()));
    d->set("amsgrad", pk::boolean(o.amsgrad()));
    d->set("foreach", pk::none());
    d->set("maximize", pk::boolean(false));
    d->set("capturable", pk::boolean(false));
    d->set("initial_lr", pk::real(schedule_.initial_lr(g)));
    d->set("max_lr", pk::real(schedule_.max_lr().at(g)));
    d->set("min_lr", pk::real(schedule_.min_lr(g)));
    d->set("base_momentum", pk::real(schedule_.base_momentum()));
    d->set("max_momentum", pk::real(schedule_.max_momentum()));
    d->set("params", params);
    groups->push_back(d);
  }
  ck.optimizer = pk::dict();
  ck.optimizer->set("state", state);
  ck.optimizer->set("param_groups", groups);
  // OneCycleLR.state_dict() (its __dict__ minus the optimizer and the bound anneal_func): after
  // N optimiser steps torch's last_epoch is N (construction steps once to 0).
  auto phase = [](double end, const char* lr0, const char* lr1, const char* m0, const char* m1) {
    auto d = pk::dict();
    d->set("end_step", pk::real(end));
    d->set("start_lr", pk::str(lr0));
    d->set("end_lr", pk::str(lr1));
    d->set("start_momentum", pk::str(m0));
    d->set("end_momentum", pk::str(m1));
    return d;
  };
  auto sch = pk::dict();
  sch->set("total_steps", pk::integer(schedule_.total_steps()));
  sch->set(
      "_schedule_phases",
      pk::list(
          {phase(schedule_.warmup_end(), "initial_lr", "max_lr", "max_momentum", "base_momentum"),
           phase(schedule_.anneal_end(), "max_lr", "min_lr", "base_momentum", "max_momentum")}));
  sch->set("cycle_momentum", pk::boolean(schedule_.cycle_momentum()));
  sch->set("use_beta1", pk::boolean(true));
  auto base_lrs = pk::list(), last_lr = pk::list();
  for (size_t g = 0; g < schedule_.max_lr().size(); ++g) {
    base_lrs->push_back(pk::real(schedule_.initial_lr(g)));
    last_lr->push_back(pk::real(schedule_.lr(s, g)));
  }
  sch->set("base_lrs", base_lrs);
  sch->set("last_epoch", pk::integer(global_step_));
  sch->set("_step_count", pk::integer(global_step_ + 1));
  sch->set("verbose", pk::boolean(false));
  sch->set("_get_lr_called_within_step", pk::boolean(false));
  sch->set("_last_lr", last_lr);
  ck.scheduler = sch;
  ck.extra = pk::dict();
  ck.extra->set("global_step", pk::integer(global_step_));
  if (partial.next_it > 0) {  // saved inside epoch `epoch` + 1
    const EpochRecord& r = partial.sums;
    auto p = pk::dict();
    p->set("next_it", pk::integer(partial.next_it));
    p->set("steps", pk::integer(r.steps));
    for (const auto& [name, v] : {std::pair<const char*, double>{"loss", r.loss},
                                  {"ce", r.ce},
                                  {"frequency", r.frequency},
                                  {"lovasz", r.lovasz},
                                  {"frequency_official", r.frequency_official},
                                  {"seconds", r.seconds},
                                  {"events", partial.events},
                                  {"points", partial.points}})
      p->set(name, pk::real(v));
    ck.extra->set("epoch_progress", p);
  }
  ck.extra->set("config", pk::str(config_to_json(cfg_)));
  ck.extra->set("best_by", pk::str(best_rule(cfg_)));  // what best_metric_value measures
  save_checkpoint(path, ck);
}

std::pair<int64_t, double> Trainer::load(const std::string& path) {
  const TrainingCheckpoint ck = load_training_checkpoint(path);
  Checkpoint weights;
  weights.path = path;
  weights.epoch = ck.epoch;
  weights.state_dict = ck.state_dict;
  load_into(*model_, weights);
  if (!ck.optimizer) throw std::invalid_argument(path + ": no optimizer state to resume from");
  const pk::ValuePtr state = ck.optimizer->at("state");
  const pk::ValuePtr groups = ck.optimizer->at("param_groups");
  if (groups->size() != optim_->param_groups().size())
    throw std::invalid_argument(path + ": optimizer has " + std::to_string(groups->size()) +
                                " parameter groups, the model " +
                                std::to_string(optim_->param_groups().size()));
  auto& opt_state = optim_->state();
  opt_state.clear();
  int64_t index = 0;
  for (size_t g = 0; g < optim_->param_groups().size(); ++g) {
    auto& group = optim_->param_groups()[g];
    const pk::ValuePtr saved = groups->items.at(g);
    if (saved->at("params")->size() != group.params().size())
      throw std::invalid_argument(path + ": optimizer group " + std::to_string(g) + " has " +
                                  std::to_string(saved->at("params")->size()) +
                                  " parameters, the model " +
                                  std::to_string(group.params().size()));
    auto& o = static_cast<torch::optim::AdamWOptions&>(group.options());
    o.lr(saved->at("lr")->as_float());
    const pk::ValuePtr betas = saved->at("betas");
    o.betas({betas->items.at(0)->as_float(), betas->items.at(1)->as_float()});
    for (const torch::Tensor& p : group.params()) {
      const pk::ValuePtr entry = state->get(index++);
      if (!entry) continue;
      auto st = std::make_unique<torch::optim::AdamWParamState>();
      st->step(int64_t(entry->at("step")->as_float()));
      st->exp_avg(pk::as_tensor(*entry->at("exp_avg")).to(p.options()).clone());
      st->exp_avg_sq(pk::as_tensor(*entry->at("exp_avg_sq")).to(p.options()).clone());
      opt_state[state_key(p)] = std::move(st);
    }
  }
  resume_point_ = {};
  if (ck.extra && ck.extra->get("epoch_progress")) {
    const pk::ValuePtr p = ck.extra->at("epoch_progress");
    resume_point_.next_it = p->at("next_it")->as_int();
    EpochRecord& r = resume_point_.sums;
    r.steps = p->at("steps")->as_int();
    r.loss = p->at("loss")->as_float();
    r.ce = p->at("ce")->as_float();
    r.frequency = p->at("frequency")->as_float();
    r.lovasz = p->at("lovasz")->as_float();
    r.frequency_official = p->at("frequency_official")->as_float();
    r.seconds = p->at("seconds")->as_float();
    resume_point_.events = p->at("events")->as_float();
    resume_point_.points = p->at("points")->as_float();
  }
  loaded_best_by_ = "da";  // checkpoints from before the rule was recorded
  if (ck.extra && ck.extra->get("best_by")) loaded_best_by_ = ck.extra->at("best_by")->as_str();
  if (ck.extra && ck.extra->get("global_step"))
    global_step_ = ck.extra->at("global_step")->as_int();
  else if (ck.scheduler && ck.scheduler->get("last_epoch"))
    global_step_ = ck.scheduler->at("last_epoch")->as_int();
  return {ck.epoch, ck.best_metric_value};
}

}  // namespace premamba
