// dualarm browser UI: hash routes (router.js), one module per view (views/), data only from the REST API
// (api.js), the names it offers from GET /api/meta (meta.js). ES modules, no build step.
import { start } from "/js/router.js";

start();
