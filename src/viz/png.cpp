#include <png.h>

#include <cerrno>
#include <cstdio>
#include <cstring>

#include "premamba/atomic_file.hpp"
#include "premamba/error.hpp"
#include "premamba/viz.hpp"

namespace premamba {

void write_png(const std::string& path, const Image& img) {
  if (img.width <= 0 || img.height <= 0) throw std::invalid_argument(path + ": empty image");
  const std::string tmp = temporary_path_for(path);
  std::FILE* f = std::fopen(tmp.c_str(), "wb");
  if (!f) {
    const int e = errno;
    discard_temporary(tmp);
    throw IoError(path + ": cannot create: " + std::strerror(e));
  }
  png_structp png = png_create_write_struct(PNG_LIBPNG_VER_STRING, nullptr, nullptr, nullptr);
  png_infop info = png ? png_create_info_struct(png) : nullptr;
  volatile bool ok = png && info;
  if (ok && setjmp(png_jmpbuf(png)))
    ok = false;  // libpng reports errors by longjmp
  else if (ok) {
    png_init_io(png, f);
    png_set_IHDR(png, info, png_uint_32(img.width), png_uint_32(img.height), 8, PNG_COLOR_TYPE_RGB,
                 PNG_INTERLACE_NONE, PNG_COMPRESSION_TYPE_DEFAULT, PNG_FILTER_TYPE_DEFAULT);
    png_write_info(png, info);
    for (int y = 0; y < img.height; ++y)
      png_write_row(png, const_cast<png_bytep>(&img.rgb[3 * size_t(y) * size_t(img.width)]));
    png_write_end(png, nullptr);
  }
  png_destroy_write_struct(&png, &info);
  ok = (std::fclose(f) == 0) && ok;
  if (!ok) {
    discard_temporary(tmp);
    throw IoError(path + ": writing the PNG failed");
  }
  move_into_place(tmp, path);
}

Image read_png(const std::string& path) {
  png_image im;
  std::memset(&im, 0, sizeof im);
  im.version = PNG_IMAGE_VERSION;
  if (!png_image_begin_read_from_file(&im, path.c_str()))
    throw FormatError(path, "", std::string("not a readable PNG: ") + im.message);
  im.format = PNG_FORMAT_RGB;
  Image out;
  out.width = int(im.width);
  out.height = int(im.height);
  out.rgb.resize(PNG_IMAGE_SIZE(im));
  if (!png_image_finish_read(&im, nullptr, out.rgb.data(), 0, nullptr))
    throw FormatError(path, "", std::string("PNG decode failed: ") + im.message);
  return out;
}

}  // namespace premamba
