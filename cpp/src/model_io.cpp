// Models reach the compiled core as Pinocchio's own serialisation of the Python model
// (pinocchio.Model.saveToString), so that every model Pinocchio builds -- from MJCF, URDF
// or code, with the changes a user made to it -- is the model the core uses.
#include <stdexcept>

#include <pinocchio/multibody.hpp>
#include <pinocchio/serialization.hpp>

#include "gproj/controller.hpp"

namespace gproj {

std::shared_ptr<Model> model_from_string(const std::string& text) {
  auto model = std::make_shared<Model>();
  try {
    model->loadFromString(text);
  } catch (const std::exception& e) {
    throw std::invalid_argument(std::string("cannot read the serialised Pinocchio model: ") + e.what());
  }
  return model;
}

}  // namespace gproj
