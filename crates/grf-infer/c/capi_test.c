/* Test program of the C ABI: open, update, reset, close, and the error paths.
 *
 * Usage: capi_test MODEL.safetensors ROWS.csv
 * ROWS.csv holds one joint state per line, "q1,q2,dq1,dq2,tau1,tau2" (rad, rad/s, N m; "nan"
 * allowed). Prints "status grf" per row (%.17g, so the numbers round-trip exactly), then the
 * first row again after grf_estimator_reset. Exits non-zero when an error path misbehaves.
 */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "grf_infer.h"

static int fail(const char *what) {
  fprintf(stderr, "capi_test: %s\n", what);
  return 1;
}

int main(int argc, char **argv) {
  if (argc != 3) return fail("usage: capi_test MODEL.safetensors ROWS.csv");

  char err[512];
  memset(err, 0, sizeof err);
  GrfEstimator *missing = grf_estimator_open("/nonexistent/grf-model.safetensors", err, sizeof err);
  if (missing != NULL) return fail("open of a missing file returned a handle");
  if (strstr(err, "/nonexistent/grf-model.safetensors") == NULL) return fail("the open error does not name the file");
  printf("missing: %s\n", err);
  char tiny[8];
  if (grf_estimator_open("/nonexistent/grf-model.safetensors", tiny, sizeof tiny) != NULL ||
      strlen(tiny) != sizeof tiny - 1)
    return fail("a short error buffer is not filled and NUL-terminated");
  if (grf_estimator_open(NULL, NULL, 0) != NULL) return fail("open(NULL) returned a handle");

  GrfEstimator *est = grf_estimator_open(argv[1], err, sizeof err);
  if (est == NULL) {
    fprintf(stderr, "capi_test: open %s: %s\n", argv[1], err);
    return 1;
  }
  double grf = 0.0;
  if (grf_estimator_update(NULL, 0, 0, 0, 0, 0, 0, &grf) != GRF_ERR_NULL || !isnan(grf))
    return fail("update(NULL handle) is not GRF_ERR_NULL with NaN out");
  if (grf_estimator_update(est, 0, 0, 0, 0, 0, 0, NULL) != GRF_ERR_NULL)
    return fail("update(NULL out) is not GRF_ERR_NULL");
  grf_estimator_reset(est);

  FILE *rows = fopen(argv[2], "r");
  if (rows == NULL) return fail("cannot open the rows file");
  double first[6];
  int n = 0;
  char line[1024];
  while (fgets(line, sizeof line, rows) != NULL) {
    double v[6];
    if (sscanf(line, "%lf,%lf,%lf,%lf,%lf,%lf", &v[0], &v[1], &v[2], &v[3], &v[4], &v[5]) != 6) continue;
    if (n == 0) memcpy(first, v, sizeof first);
    int rc = grf_estimator_update(est, v[0], v[1], v[2], v[3], v[4], v[5], &grf);
    printf("%d %.17g\n", rc, grf);
    n++;
  }
  fclose(rows);
  if (n == 0) return fail("no rows read");
  grf_estimator_reset(est);
  int rc = grf_estimator_update(est, first[0], first[1], first[2], first[3], first[4], first[5], &grf);
  printf("reset: %d %.17g\n", rc, grf);
  grf_estimator_close(est);
  grf_estimator_close(NULL);
  return 0;
}
