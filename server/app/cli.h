// Sub-commands of the `chameleon` program.
#pragma once

namespace chameleon {
int paint_main(int argc, char** argv);  // chameleon paint ...
int view_main(int argc, char** argv);   // chameleon view ...
int serve_main(int argc, char** argv);  // chameleon serve ... (server/net)
}  // namespace chameleon
